# Two commands do everything on a fresh machine; each sets up the virtual environment it needs.
#   make demo   solve the built-in §5 batch and write results/ (trajectories.npz, preview.png)
#   make test   lint (ruff) and the whole test suite (pytest), CPU only
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python

.PHONY: demo test reproduce bench clean fuzz fuzz-parallel test-limits test-long bench-limits

# (re)build the environment whenever pyproject.toml changes
$(VENV)/.installed: pyproject.toml .ci/constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c .ci/constraints.txt -e ".[test]"
	touch $@

demo: $(VENV)/.installed
	$(VENV)/bin/lqtjax generate --out results

test: $(VENV)/.installed
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -n auto --dist loadfile --durations=10

reproduce: $(VENV)/.installed
	$(VENV)/bin/lqtjax reproduce --out results/paper

bench: $(VENV)/.installed
	$(PY) experiments/bench_solve.py --out results/bench_solve.json

clean:
	rm -rf results .pytest_cache .ruff_cache

# property-based fuzzing against the independent oracles (tests/oracles.py), long profile:
# 11,000 discrete and 1,200 continuous draws (>= 10,000 / 1,000 counted); summary in results/fuzz_report.json;
# and the limit families of issue 19 against the dense QP (tests/constrained/test_fuzz_limits.py,
# 120 draws of 6 paths, N up to 2000, the QP solved up to N = 1000; not timed: hours, the dense
# QP is O(N^3)), summary in results/fuzz_limits_report.json
FUZZ_FILES := tests/core/test_fuzz.py tests/constrained/test_fuzz_limits.py
fuzz: $(VENV)/.installed
	mkdir -p results
	LQTJAX_FUZZ=long LQTJAX_FUZZ_COLLECT=1 LQTJAX_FUZZ_REPORT=results/fuzz_report.json \
		LQTJAX_FUZZ_LIMITS_REPORT=results/fuzz_limits_report.json \
		$(PY) -m pytest -q -s -p no:cacheprovider $(FUZZ_FILES) -k "test_fuzz_ or summary"

# the same long profile split over FUZZ_JOBS processes (one shard each, own seeds), then merged
FUZZ_JOBS ?= $(shell nproc)
fuzz-parallel: $(VENV)/.installed
	mkdir -p results/fuzz
	seq 0 $$(($(FUZZ_JOBS) - 1)) | xargs -P $(FUZZ_JOBS) -I{} env LQTJAX_FUZZ=long \
		LQTJAX_FUZZ_COLLECT=1 LQTJAX_FUZZ_SHARD={}/$(FUZZ_JOBS) \
		LQTJAX_FUZZ_REPORT=results/fuzz/shard-{}.json \
		LQTJAX_FUZZ_LIMITS_REPORT=results/fuzz/limits-shard-{}.json \
		$(PY) -m pytest -q -p no:cacheprovider $(FUZZ_FILES) -k "test_fuzz_ or summary" \
		> results/fuzz/log.txt 2>&1 || true
	$(PY) tests/fuzz_merge.py results/fuzz_report.json results/fuzz/shard-*.json
	$(PY) tests/fuzz_merge.py results/fuzz_limits_report.json results/fuzz/limits-shard-*.json

# the long constrained-LQT tests (dense QP with terminal rows, random paths, time scaling, float32,
# the random families of issue 19 against the dense QP, their fuzzing in the medium profile,
# torque limits' infeasible timing)
test-limits: $(VENV)/.installed
	LQTJAX_CONSTRAINED=full LQTJAX_LONG=1 LQTJAX_FUZZ=medium $(PY) -m pytest -q -p no:cacheprovider \
		tests/constrained tests/mjx/test_torque_limits.py

# every opt-in test kept out of the 15-minute default (limits, decoupled float32, the tuning
# timing run, the fuzz regressions of the parallel strategy)
test-long: $(VENV)/.installed
	LQTJAX_CONSTRAINED=full LQTJAX_DECOUPLE_ALL=1 LQTJAX_LONG=1 LQTJAX_FUZZ=medium \
		$(PY) -m pytest -q -n auto --dist loadfile

# hard v/a/j limits beside Ruckig and TOPP-RA (installs the bench-limits extra)
bench-limits: $(VENV)/.installed
	$(PY) -m pip install -q -e ".[bench-limits]"
	$(PY) experiments/limits_vs_peers.py --out results
