# Two commands do all set-up on a fresh machine (idempotent):
#   make demo   - the main job: the Go1 walks the paper's two-obstacle scenario, outputs in out/demo
#   make test   - the test suite (pytest on both cores); `make test-fast` skips the slow closed-loop runs
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
DEPS := $(VENV)/.stamp-deps
OSMESA := $(VENV)/.stamp-osmesa
OUT ?= out/demo
export MUJOCO_GL ?= osmesa
export OPENBLAS_NUM_THREADS ?= 1
# Bytecode is cached (__pycache__, git-ignored; numba keeps its kernels there too): a PYTHONDONTWRITEBYTECODE
# from the environment (this machine sets it) is dropped, as each process of a run would otherwise compile the
# stack's modules again, and the packages' too (uv installs no bytecode; `deps` imports what a run imports)
unexport PYTHONDONTWRITEBYTECODE

.PHONY: demo test test-fast bench deps clean reference-bag

# numba's kernels compiled once into its on-disk cache (a few seconds when nothing changed), and the
# modules a run imports, so that their bytecode is cached too; one process a module, two at once.
# Then the Go1's COLLADA meshes converted for the videos and viewers (common.meshes: STL and glb in
# ~/.cache/legged_density_planner/meshes, about 6 s the first time, nothing after)
KERNEL_MODULES := wbc_qp.kernels state_estimator.kernels centroidal_nmpc.kernels legged_density_planner.planning.kernels legged_density_planner.common.kernels obstacle_mapper.kernels mujoco_bridge.kernels body_planner.kernels
WARM_MODULES := $(KERNEL_MODULES) legged_density_planner.stack.cli matplotlib.pyplot

deps: $(DEPS) $(OSMESA)
	@printf '%s\n' $(WARM_MODULES) | xargs -P 2 -I{} $(BIN)/python -c 'import {}'
	@$(BIN)/python -m legged_density_planner.common.meshes --quiet \
	  || echo "make deps: the Go1's meshes were not converted (above): videos draw it in collision primitives"

# uv (from PyPI) installs what pip would, about four times faster (README, "Tests"); where uv
# cannot be installed or fails, pip does the same install
INSTALL = $(BIN)/python -m uv pip install --quiet --python $(BIN)/python $(1) || $(BIN)/python -m pip install --quiet $(1)

$(DEPS): requirements.txt setup.py package.xml
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "Python 3.11 is needed, found " + sys.version' 
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet uv || echo "uv not installed: pip installs the dependencies"
	$(call INSTALL,-r requirements.txt)
	$(call INSTALL,--no-build-isolation -e ".[sweep]")   # with the optional Dask extra
	touch $@

# Offscreen rendering (pictures and videos of runs) needs Debian's libosmesa6.
$(OSMESA):
	@if ! ldconfig -p | grep -q libOSMesa; then \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq libosmesa6; \
	fi
	@mkdir -p $(VENV) && touch $@

demo: deps
	$(BIN)/legged-nav run paper_two_obstacles --out $(OUT) --video

# Both cores, then the realtime tests alone; one closing line (test/run_suite.py, README "Tests").
test: deps
	$(BIN)/python test/run_suite.py

test-fast: deps
	$(BIN)/python test/run_suite.py -m "not slow"

bench: deps
	$(BIN)/python -m pip install --quiet "ompl>=2,<3"   # the planner benchmark's comparison (optional dependency)
	$(BIN)/python benchmarks/bench_bridge.py
	$(BIN)/python benchmarks/bench_planner.py
	$(BIN)/python benchmarks/bench_nmpc.py
	$(BIN)/python benchmarks/bench_speed.py
	$(BIN)/python benchmarks/bench_wbc.py
	$(BIN)/python benchmarks/bench_estimator.py
	$(BIN)/python benchmarks/bench_stack.py
	$(BIN)/python benchmarks/bench_replay.py
	$(BIN)/python benchmarks/bench_overhead.py
	$(BIN)/python benchmarks/bench_foxglove.py
	$(BIN)/python benchmarks/bench_lidar.py
	$(BIN)/python benchmarks/bench_perception.py

# Re-record test/data/reference_run, the run the bag-driven regression tests replay
# (test/test_regression.py): after a change that is meant to alter a node's output.
reference-bag: deps
	$(BIN)/python test/data/make_reference_run.py

clean:
	rm -rf $(VENV) build install log out
