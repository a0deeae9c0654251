# Two entry points: `make demo` (the main job) and `make test`. Both set up .venv/ first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install demo test fuzz bench soak faults checks clean

install: $(STAMP)

$(STAMP): pyproject.toml scripts/system-deps.sh
	scripts/system-deps.sh
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || { echo "Python 3.11+ is needed (found $$($(PYTHON) --version))"; exit 1; }
	[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[all,test]'
	touch $(STAMP)

demo: install
	$(VENV)/bin/visnav demo --out out/demo

test: install
	$(PY) -m pytest -q

# the parsers' fuzzing and the maths' property tests, LONG_SCALE (50) x the examples of `make test` (about 50 min);
# the tally (executions, outcomes, contract violations per parser) in benchmarks/results/fuzz.json
fuzz: install
	HYPOTHESIS_PROFILE=long FUZZ_REPORT=benchmarks/results/fuzz.json $(PY) -m pytest -q -p no:cacheprovider \
		tests/test_fuzz_parsers.py tests/test_properties_math.py; status=$$?; \
	$(PY) tests/fuzzing.py benchmarks/results/fuzz.json; exit $$status

# every benchmark writes benchmarks/results/<its name>.json
bench: install
	set -e; for b in benchmarks/*.py; do echo "== $$b"; $(PY) $$b; done

# `visnav nav --live` on emulated devices at real rates for 10 minutes: benchmarks/results/soak.json
soak: install
	$(PY) benchmarks/soak.py --minutes 10

# the fault tests with every fault point (CI runs 3 per command)
faults: install
	VISNAV_FAULT_POINTS=5 $(PY) -m pytest -q tests/test_faults_outputs.py tests/test_live_faults.py

checks: install
	../shared/checks/run-all

clean:
	rm -rf $(VENV) out build *.egg-info
