# lfcc: one-command set-up and the pipeline's entry points. Every target depends on setup.
PYTHON ?= python3
VENV ?= .venv
# Choose your torch here, e.g. TORCH_SPEC="torch==2.13.0" (CPU wheel on this machine's disk)
# or a CUDA build: make setup TORCH_SPEC="torch==2.13.0" PIP_EXTRA="--index-url ..."
TORCH_SPEC ?= torch==2.13.0
PIP_EXTRA ?=
BIN := $(VENV)/bin
LFCC := $(BIN)/lfcc
STAMP := $(VENV)/.lfcc-setup-stamp
SOURCES := pyproject.toml setup.py $(shell find csrc -name '*.cpp' -o -name '*.h' -o -name '*.cu' 2>/dev/null)
ARGS ?=
# pytest-xdist workers for `make test` (each test still runs alone in its worker)
TEST_WORKERS ?= 2

.PHONY: setup data train eval report demo test bench clean

setup: $(STAMP)

# --copies: SPlisHSPlasH finds its resources through /proc/self/exe (reference-notes §7).
# --no-build-isolation: an isolated build would fetch another torch.
$(STAMP): $(SOURCES)
	@test -x $(BIN)/python || $(PYTHON) -m venv --copies $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip setuptools wheel
	$(BIN)/python -m pip install -q $(PIP_EXTRA) "$(TORCH_SPEC)"
	$(BIN)/python -m pip install -q --no-build-isolation -e ".[test]"
	@touch $(STAMP)

data: setup
	$(LFCC) data $(ARGS)

train: setup
	$(LFCC) train $(ARGS)

eval: setup
	$(LFCC) eval $(ARGS)

report: setup
	$(LFCC) report $(ARGS)

demo: setup
	$(LFCC) demo $(ARGS)

test: setup
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) $(ARGS)

# Open3D's ops are the speed reference when they install (open3d-cpu 0.20.0 matches
# torch 2.13.0 CPU; it needs Debian's libusb-1.0-0); the bench runs without them too.
bench: setup
	-@$(BIN)/python -c "import open3d" 2>/dev/null || $(BIN)/python -m pip install -q "open3d-cpu==0.20.0"
	$(LFCC) bench bench.target=ops $(ARGS)
	$(LFCC) bench bench.target=groundtruth $(ARGS)
	$(LFCC) bench bench.target=train $(ARGS)

clean:
	rm -rf build *.egg-info pipeline/_C*.so lfcc-out .pytest_cache
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
