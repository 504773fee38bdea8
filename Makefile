# Scan Retarget: one command sets up and runs the demo, one sets up and runs the tests.
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo test data motions clean zip

$(STAMP): requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	touch $(STAMP)

setup: $(STAMP)

# the data engine's demo: one synthetic case (PLY scans, PLY target, gt.npz) and its pictures
demo: $(STAMP)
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
