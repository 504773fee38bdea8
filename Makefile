# Scan Retarget: one command sets up and runs the demo, one sets up and runs the tests.
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo test data motions clean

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
