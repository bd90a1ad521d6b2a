# Two entry points for a fresh machine: `make demo` and `make test`. Both create .venv first.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo reproduce test bench clean
setup: $(STAMP)

$(STAMP): requirements.txt setup.py package.xml
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -r requirements.txt
	$(VENV)/bin/pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

demo: setup
	$(VENV)/bin/svm_friction_pipeline --duration 20 --out out/demo --overwrite

reproduce: setup
	$(PY) -m svm_friction_ros.reproduce --out out/reproduction

test: setup
	$(PY) -m pytest

clean:
	rm -rf $(VENV) out build install log
