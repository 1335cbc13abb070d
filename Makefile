# The two commands of the README are `make test` and `make reproduce`.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
NAME   ?= thesis
SEEDS  ?= 10
WORKERS ?= 2
# pytest's processes (pytest-xdist); each test file runs in one of them, so its fixtures are built once.
TEST_WORKERS ?= 2

.PHONY: test reproduce reproduce-dynamic reproduce-real reproduce-real-vp reproduce-all lab lock bench bench-profile bench-study bench-fastslam2 parameters answers clean-venv

# The venv is rebuilt whenever environment.lock or pyproject.toml is newer than it.
$(STAMP): environment.lock pyproject.toml
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	@# uv installs the lock in about 15 s (pip: about 60 s of one core); uv itself comes from the lock, by
	@# its hashes.  pip does it all where uv cannot run.
	awk '/^uv==/ {p = 1} p {print} p && !/\\$$/ {exit}' environment.lock > $(VENV)/uv.lock.txt
	{ $(BIN)/python -m pip install --quiet --disable-pip-version-check --require-hashes --no-deps -r $(VENV)/uv.lock.txt \
	  && $(BIN)/uv pip install --quiet --python $(BIN)/python --require-hashes --compile-bytecode -r environment.lock; } \
	  || $(BIN)/python -m pip install --quiet --disable-pip-version-check --require-hashes -r environment.lock
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	$(BIN)/python -m ipykernel install --prefix $(VENV) --name python3 > /dev/null
	@# Compile the numba filter kernels into their on-disk cache once (60-90 s).
	$(BIN)/python -c "from fastslam_lite.slam.filter import warm_up; warm_up()"
	touch $(STAMP)

# Every test, the slow ones too (pytest -m "not slow" leaves out the sweeps, notebooks and subprocesses:
# docs/usage.md); the longest files first, in the order of tests/conftest.py.
test: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

reproduce: $(STAMP)
	$(BIN)/fastslam-lite sweep --name $(NAME) --seeds $(SEEDS) --workers $(WORKERS) --sensitivity
	$(BIN)/python -m fastslam_lite.study.answers

# The second study (when does negative information help?): data/runs/dynamic, reports/dynamic.
reproduce-dynamic: $(STAMP)
	$(BIN)/fastslam-lite sweep --study dynamic --seeds $(SEEDS) --workers $(WORKERS)
	$(BIN)/python -m fastslam_lite.study.answers

# The third study (real robots, issue 25): the five MRCLAM-6 robots, known and unknown association, every
# variant and both references, 10 seeds, the whole drive (docs/protocol.md); data/runs/real, reports/real
# (about 4.5 min).  Victoria Park is a run set of its own (every variant, 10 seeds; about 11 min: one
# configuration, so one worker): data/runs/real-vp, reports/real-vp.  The data are read from
# ../shared/datasets/ (REAL_DATA=--set dataset_folder=... for a download elsewhere).
REAL_RECORDINGS ?= mrclam-1,mrclam-2,mrclam-3,mrclam-4,mrclam-5
reproduce-real: $(STAMP)
	$(BIN)/fastslam-lite sweep --study real --seeds $(SEEDS) --workers $(WORKERS) --recordings $(REAL_RECORDINGS) \
		--set association=both $(REAL_DATA)

reproduce-real-vp: $(STAMP)
	$(BIN)/fastslam-lite sweep --study real --name real-vp --seeds $(SEEDS) --workers 1 --recordings victoria-park \
		$(REAL_DATA)

reproduce-all: reproduce reproduce-dynamic reproduce-real reproduce-real-vp

# JupyterLab refuses to start as root (a container's usual user) unless told --allow-root.
lab: $(STAMP)
	$(BIN)/jupyter lab notebooks/$(if $(filter 0,$(shell id -u)), --allow-root)

# The files made from the declarations: the configuration notebook's parameters cell,
# docs/parameters.md and docs/run-records.md (a test fails while they differ).
parameters: $(STAMP)
	$(BIN)/python -m fastslam_lite.study.derived

# The answer sections of README.md and docs/results.md, made from the committed tables under
# reports/ (run after make reproduce / reproduce-dynamic; a test fails while they differ).
answers: $(STAMP)
	$(BIN)/python -m fastslam_lite.study.answers

# Timings go to benchmarks/results.md: bench, the filter's benchmark table (a few minutes);
# bench-study, what make reproduce and make reproduce-dynamic run, in a temporary folder (many minutes).
bench: $(STAMP)
	$(BIN)/python benchmarks/bench.py

# bench-profile: the kernel's cycles phase by phase (noise, predict, ..., resample), from an
# instrumented copy of the package in a temporary folder, and the C library's share by perf (about 5 minutes).
bench-profile: $(STAMP)
	$(BIN)/python benchmarks/bench_profile.py

bench-study: $(STAMP)
	$(BIN)/python benchmarks/bench_study.py
	$(BIN)/python benchmarks/bench_study.py --study dynamic

# bench-fastslam2: FastSLAM 2.0 against 1.0, issue 23's table (accuracy, clutter, error against N,
# NEES, cost; about 10 minutes) and benchmarks/fastslam2_particles.png.
bench-fastslam2: $(STAMP)
	$(BIN)/python benchmarks/bench_fastslam2.py

# Regenerate the pinned, hashed lock from pyproject.toml (needs uv: pip install uv).
# uv keeps the versions already in the output file, so start from the current pins: adding a
# dependency then changes nothing else (numpy's version is part of the bit-identical results).
lock:
	grep -v '^#' environment.lock > environment.lock.tmp || true
	uv pip compile pyproject.toml --extra test --extra build --generate-hashes --python-version 3.11 \
		--output-file environment.lock.tmp --quiet --no-header
	{ printf '%s\n' \
	  '# environment.lock: a pip-format requirements lock with hashes for Python 3.11.' \
	  '# Install: python3.11 -m pip install --require-hashes -r environment.lock' \
	  '#          then: pip install --no-deps --no-build-isolation -e .' \
	  '# Regenerate (make lock):' \
	  '#   uv pip compile pyproject.toml --extra test --extra build --generate-hashes --python-version 3.11 --output-file environment.lock' ; \
	  cat environment.lock.tmp; } > environment.lock
	rm -f environment.lock.tmp

clean-venv:
	rm -rf $(VENV)
