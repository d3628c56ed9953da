# fenform: `make demo` runs the main job, `make test` the whole suite.
# Both install what is missing first (tools/setup.sh), and nothing on a second run.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
# OpenMPI refuses root without these; harmless otherwise
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1
# one thread per MPI rank
export OMP_NUM_THREADS := 1
MPIRUN ?= mpirun -n 2
PYTEST_ARGS ?=

.PHONY: setup demo demo-inflation test test-serial test-mpi test-fast bench bench-forming clean

setup:
	@bash tools/setup.sh

# the main job: the design loop at its defaults (h = 8 mm): the designed strips un-formed from the
# twisted plate through a surrogate forming (the UD stack's, then the kinematic baseline's) to the flat
# steered preform and its CTS path, that preform formed again, measured against the design and
# corrected (minutes on one core);
# demo-inflation: the inflation scene
demo: setup
	$(VENV)/bin/fenform run twisted-plate-pipeline --out results/demo

demo-inflation: setup
	$(VENV)/bin/fenform run inflation --out results/demo-inflation

test: setup
	$(PY) -m pytest -q --color=no $(PYTEST_ARGS) tests
	$(MPIRUN) tools/rank0-output.sh $(PY) -m pytest -q --color=no -m "not serial" -p no:cacheprovider $(PYTEST_ARGS) tests

# quick local loop: no slow cases, serial only
test-fast: setup
	$(PY) -m pytest -q -m "not slow" $(PYTEST_ARGS) tests

bench: setup
	$(PY) benchmarks/bench_inflation.py
	$(PY) benchmarks/bench_design.py
	$(PY) benchmarks/bench_design_field.py
	$(PY) benchmarks/bench_tools.py
	$(PY) benchmarks/bench_capstan.py
	$(PY) benchmarks/bench_dynamics.py
	$(PY) benchmarks/bench_dynamic_cases.py
	$(PY) benchmarks/bench_quasistatic.py
	$(PY) benchmarks/bench_kernels.py

# the forming scene's P1 stack at h = 16, 12, 8 mm serially and 8 mm on 2 ranks (a few minutes)
bench-forming: setup
	$(PY) benchmarks/bench_forming.py --h 16 12 8 --ranks 1 --set degree=1
	$(PY) benchmarks/bench_forming.py --h 8 --ranks 2 --set degree=1 --out results/bench/forming-2ranks

clean:
	rm -rf results .pytest_cache
