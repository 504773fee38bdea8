# Scan Retarget: one command sets up and runs the demo, one sets up and runs the tests.
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo demo-data test data motions clean zip eval benchmark train ship

$(STAMP): requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	touch $(STAMP)

setup: $(STAMP)

# the demo: retarget the bundled sequence onto the bundled target headless, in Blender (bpy):
# out/demo/retarget.glb, retarget.blend, retarget.npz and the preview picture preview.png
demo: $(STAMP)
	$(PY) ops/headless.py --source nets/data/demo/source --target nets/data/demo/target.ply \
		--export out/demo/retarget.glb --save-npz out/demo/retarget.npz --save-blend out/demo/retarget.blend
	$(PY) -m nets.demo --preview out/demo/retarget.npz --out out/demo
	$(PY) -m addon.render out/demo/preview.scene.npz

# the data engine's demo: one synthetic case (PLY scans, PLY target, gt.npz) and its pictures
demo-data: $(STAMP)
	$(PY) -m nets.demo --out out/demo
	$(PY) -m addon.render out/demo/*.scene.npz

test: $(STAMP)
	$(PY) -m pytest -q tests

motions: $(STAMP)
	$(PY) -m nets.dataset motions

# training data (cache/train) and the test set (cache/testset)
data: $(STAMP)
	$(PY) -m nets.dataset train
	$(PY) -m nets.dataset test

clean:
	rm -rf out build dist

BLENDER_EXT := $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py

# the extension zip, built and validated with Blender's own tool
zip: $(STAMP)
	mkdir -p dist
	$(PY) $(BLENDER_EXT) build --source-dir . --output-dir dist
	$(PY) $(BLENDER_EXT) validate dist/scan_retarget-*.zip

# training (resumable; weights and logs in cache/runs/<preset>), evaluation, speed
train: $(STAMP)
	$(PY) -m nets.train all --preset compact

eval: $(STAMP)
	test -f cache/testset/cases.json || $(PY) -m nets.dataset test
	$(PY) -m nets.evaluate --preset compact

benchmark: $(STAMP)
	$(PY) -m nets.benchmark
	$(PY) -m nets.benchmark --runtime numpy --out docs/benchmark_numpy.md
	test -f out/demo/case_07_01/gt.npz || $(PY) -m nets.demo --out out/demo
	$(PY) -m addon.bench_blender out/demo/case_07_01

# ship the trained compact run (weights, loss logs, TRAINING.md with the evaluation table)
ship: $(STAMP)
	$(PY) -m nets.train ship --run cache/runs/compact --dest nets/weights/compact
