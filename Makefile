# Scan Retarget: one command sets up and runs the demo, one sets up and runs the tests.
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo demo-data test data motions clean zip eval variety benchmark train train-first ship test-blender-4.2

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
	$(PY) -m nets.evaluation.demo --preview out/demo/retarget.npz --out out/demo
	$(PY) -m dev.render out/demo/preview.scene.npz

# the data engine's demo: one synthetic case (PLY scans, PLY target, gt.npz) and its pictures
demo-data: $(STAMP)
	$(PY) -m nets.evaluation.demo --out out/demo
	$(PY) -m dev.render out/demo/*.scene.npz

test: $(STAMP)
	$(PY) -m pytest -q tests

motions: $(STAMP)
	$(PY) -m nets.engine.dataset motions

# the test set (cache/testset); training draws its data on the fly from a body pool built on first use
data: $(STAMP)
	$(PY) -m nets.engine.dataset test

clean:
	rm -rf out build dist

BLENDER_EXT := $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py

# the extension zip, built and validated with Blender's own tool
zip: $(STAMP)
	mkdir -p dist
	$(PY) $(BLENDER_EXT) build --source-dir . --output-dir dist
	$(PY) $(BLENDER_EXT) validate dist/scan_retarget-*.zip

# training, evaluation, speed
# every stage from scratch (nets.training.recipe: SKR beside SKIN and SMRM, the four refiners, SMRM fine-tuned on
# the runtime's readings), 114.8 minutes of this 2-core machine from an empty cache (docs/training_from_scratch.md):
# a complete weights folder, cache/scratch/weights,
# which the runtime reads (--weights); stages that finished are kept when it is run again. Evaluate it with
#   python -m nets.evaluation.evaluate --weights cache/scratch/weights --out cache/scratch/eval.md
# The shipped weights were trained far longer (nets/weights/compact/TRAINING.md has every command and its minutes)
train: $(STAMP)
	$(PY) -m nets.training.recipe

# the first shipped weights' recipe (SKR, SKIN, SMRM only: runs in cache/runs/compact and cache/runs/compact_ft, the
# SKR-read windows in cache/skr_windows.npz), which `make ship` ships and fits the refiners for
TRAIN := $(PY) -m nets.training.train
train-first: $(STAMP)
	$(TRAIN) skr --minutes 62 --steps 200000 --threads 1 --val-every 500 --lr 1e-3 --no-resume & \
	( $(TRAIN) skin --minutes 10 --steps 100000 --threads 1 --val-every 500 --lr 1e-3 --no-resume && \
	  $(TRAIN) smrm --minutes 32 --steps 100000 --threads 1 --val-every 500 --lr 1e-3 --context 60 --no-resume && \
	  $(PY) -m nets.training.skr_windows --skr cache/runs/compact/skr_best.safetensors --windows 300 --context 60 && \
	  $(TRAIN) smrm --minutes 15 --steps 100000 --threads 1 --val-every 250 --lr 3e-4 --context 60 \
	    --skr-windows cache/skr_windows.npz --init cache/runs/compact/smrm_best.safetensors --joint-filter 0.4 0.1 \
	    --out cache/runs/compact_ft --no-resume ) ; wait
	$(TRAIN) skr --minutes 45 --steps 200000 --threads 1 --val-every 500 --lr 3e-4

eval: $(STAMP)
	test -f cache/testset/cases.json || $(PY) -m nets.engine.dataset test
	$(PY) -m nets.evaluation.evaluate --preset compact

# motions unlike walking (training clips on other bodies): docs/eval_variety.md
variety: $(STAMP)
	$(PY) -m nets.evaluation.variety

benchmark: $(STAMP)
	$(PY) -m nets.evaluation.benchmark
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m nets.evaluation.benchmark --interleaved --frames 300
	$(PY) -m nets.evaluation.stability --frames 10000
	$(PY) -m nets.evaluation.memory
	test -f out/demo/case_07_01/gt.npz || $(PY) -m nets.evaluation.demo --out out/demo
	$(PY) -m dev.bench_blender out/demo/case_07_01

# ship the runs of `make train-first` (weights, loss logs, TRAINING.md with the evaluation table), then fit the
# T-pose refiner for the shipped SKR (about 10 minutes: 1,600 fresh bodies read by it) and, with it, the
# source refiner (1,440 fresh sequences and 480 more with the legs bent, read by the runtime in two processes,
# then a per-frame MLP fitted twice, a temporal one (--window 1 2 4 8) twice on the same readings, and the two
# joined, the correction their mean: about 80 minutes), then the point refiner after it (500 fresh sequences read
# in two processes, about 7 minutes, then its network fitted twice side by side, about 9 minutes) and the second
# point refiner after that (500 other fresh sequences read with the first, about 7 minutes, fitted about 11)
ship: $(STAMP)
	$(PY) -m nets.training.train ship
	$(PY) -m nets.training.rest_refiner --weights nets/weights/compact --write
	$(PY) -m nets.training.source_refiner --weights nets/weights/compact --sequences 1440 --bent 480 --jobs 2 --write \
	  --out docs/source_refiner.md
	cp nets/weights/compact/source_refiner.npz cache/source_refiner_frame.npz
	$(PY) -m nets.training.source_refiner --weights nets/weights/compact --sequences 1440 --bent 480 --jobs 2 --write \
	  --window 1 2 4 8 --out docs/source_refiner_window.md
	$(PY) -m nets.training.source_refiner --weights nets/weights/compact --join cache/source_refiner_frame.npz \
	  nets/weights/compact/source_refiner.npz
	$(PY) -m nets.training.point_refiner --weights nets/weights/compact --sequences 400 --bent 100 --jobs 2 --write \
	  --out docs/point_refiner.md
	$(PY) -m nets.training.point_refiner --weights nets/weights/compact --sequences 400 --bent 100 --jobs 2 --write \
	  --stage 2 --out docs/point_refiner_2.md

# CI's version matrix: `make test` runs the Blender tests on the bpy module of Blender 5.0 (requirements.txt);
# this runs them again on the bpy module of Blender 4.2 LTS, in its own virtual environment (the headless
# script's tests, which do not depend on the Blender version, run once, in `make test`)
VENV42  ?= build/venv-bpy4.2
PY42    := $(VENV42)/bin/python
STAMP42 := $(VENV42)/.installed

$(STAMP42):
	test -x $(PY42) || $(PYTHON) -m venv $(VENV42)
	$(PY42) -m pip install -q --upgrade pip
	$(PY42) -m pip install -q bpy==4.2.23 numpy==1.26.4
	touch $(STAMP42)

test-blender-4.2: $(STAMP) $(STAMP42)
	SCAN_RETARGET_BPY_PYTHON=$(abspath $(PY42)) SCAN_RETARGET_BPY_VERSION=4.2 \
		$(PY) -m pytest -q tests/test_blender_extension.py tests/test_blender_behaviour.py tests/test_probe_export.py tests/test_probe_long.py -k "not headless"
