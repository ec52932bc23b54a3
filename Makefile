# imucap: the two commands of the README are `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
# the demo installs what the product needs to run; the tests, benchmarks and the soak add the
# test-only extra (peer filters, readers, Chromium driver, Blender's bpy) on top of it
STAMP  := $(VENV)/.installed
DEV_STAMP := $(VENV)/.installed-dev

.PHONY: setup setup-dev demo test bench soak soak-ci clean numba-cache numba-warm

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e .
	touch $(STAMP)

$(DEV_STAMP): $(STAMP) pyproject.toml
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(DEV_STAMP)

setup: $(STAMP)

setup-dev: $(DEV_STAMP)

# numba's on-disk cache (fusion/__pycache__/*.nbi, *.nbc) does not notice an edit to a
# function that a cached kernel calls from another module: drop it when any fusion source
# changed since it was made
NUMBA_SRC := $(VENV)/.numba-sources
numba-cache: $(STAMP)
	@h=$$(find fusion -name "*.py" | sort | xargs cat | sha1sum); \
	if [ "$$h" != "$$(cat $(NUMBA_SRC) 2>/dev/null)" ]; then \
		find fusion -name '*.nbi' -delete -o -name '*.nbc' -delete; echo "$$h" > $(NUMBA_SRC); fi

## the live server's kernels compiled once into numba's cache (fusion's and backend's
## `__pycache__`): on a fresh clone that is about 45 s of CPU, which every test process starting a
## server would pay at once, close to the harness's 90-s start limit on a busy host
numba-warm: numba-cache
	$(PY) -c "from backend.live.pipeline import warm_up; warm_up()"

## the main job
demo: $(STAMP) numba-cache
	$(VENV)/bin/imucap serve --demo

# Khronos' glTF validator (npm, test-only): the glb export is checked with it
GLTF_VALIDATOR := $(VENV)/node/node_modules/gltf-validator
$(GLTF_VALIDATOR)/package.json:
	@if command -v npm >/dev/null 2>&1; then \
		npm install --silent --no-save --no-audit --no-fund --prefix $(VENV)/node gltf-validator@2.0.0-dev.3.10; \
	else echo "npm not found: the glTF validator test will be skipped"; fi

## the whole test suite: lint and format checks, then pytest on two workers (a file's tests stay on
## one worker, in file order: module fixtures such as the pages' server are built once)
test: $(DEV_STAMP) numba-warm $(GLTF_VALIDATOR)/package.json
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	IMUCAP_GLTF_VALIDATOR=$(abspath $(GLTF_VALIDATOR)) $(PY) -m pytest -q -n 2 --dist loadfile

## the soak (docs/reliability.md section 5): 3 suits x 40 nodes x 100 Hz, 3 WebSocket clients,
## a 3D-view client and a recording; `make soak` is the full 10 minutes against the targets (exit
## status 1 when one is missed: p99 pose latency 5 ms, RSS growth 10 %, no loss). soak-ci is CI's
## 60-s run: the same limits except p99 <= 20 ms, because on the shared 2-vCPU machines the 60-s
## p99 moved between 3.6 and 8.3 ms from run to run with the 3D view in the server's process (3.0 ms
## with the view in its own process, docs/reliability.md 5d): a regression alarm, not the target
SOAK_LIMITS := --max-p99-ms 5 --max-growth 0.1 --max-loss 0
SOAK_CI_LIMITS := --max-p99-ms 20 --max-growth 0.1 --max-loss 0
soak-ci: $(DEV_STAMP) numba-cache
	$(PY) benchmarks/soak.py --seconds 60 $(SOAK_CI_LIMITS)

soak: $(DEV_STAMP) numba-cache
	$(PY) benchmarks/soak.py --seconds 600 $(SOAK_LIMITS)

bench: $(DEV_STAMP) numba-cache
	$(PY) benchmarks/orientation_accuracy.py
	$(PY) benchmarks/orientation_speed.py
	$(PY) benchmarks/displacement_footshoe.py
	$(PY) benchmarks/ingest_capacity.py
	$(PY) benchmarks/simulate_speed.py
	$(PY) benchmarks/skeleton_evaluate.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
