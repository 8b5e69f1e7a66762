# sim2real-pose: setup, demo and tests. See README.md ("Quick start").
#   make demo          set up everything, then run the main job (the built-in demo)
#   make test          set up everything, then run the test suite (what CI runs), with the 20 slowest tests
#   make test-fast     the suite without the tests marked slow (training, subprocesses): the edit-test loop
#   make lock          regenerate requirements.lock from the newest releases within pyproject's ranges
#   make test-latest   the suite in a throwaway venv with the newest releases and no lock (early warning; not in CI)
VENV   ?= .venv
PYTHON ?= python3
PY      = $(VENV)/bin/python
OUT    ?= out/demo
LOCK    = requirements.lock
# torch is pinned to the CPU build that pip finds on these machines; an unpinned torch may pull a multi-GB CUDA build.
TORCH   = torch==2.13.0
# Throwaway venvs (outside the checkout, so nothing they leave is committed).
LOCK_VENV   ?= /tmp/s2r-lock-venv
LATEST_VENV ?= /tmp/s2r-latest-venv
# System packages for headless OpenGL (EGL through Mesa's software rasteriser; OSMesa as fallback).
GL_PKGS = libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libosmesa6

.PHONY: setup gl demo test test-fast lint bench lock test-latest clean

# Everything through the lock: the versions the suite passed with (see requirements.lock's header).
$(VENV)/.installed: pyproject.toml $(LOCK)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -c $(LOCK) --upgrade pip
	$(PY) -m pip install -q -c $(LOCK) $(TORCH)
	$(PY) -m pip install -q -c $(LOCK) -e ".[test,ray]"
	touch $@

# Headless OpenGL: install the Mesa packages when missing and we may (root with apt-get), then check.
gl: $(VENV)/.installed
	@$(PY) -m synth.glcheck >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing headless OpenGL packages: $(GL_PKGS)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(GL_PKGS) >/dev/null; \
	  fi; }
	@$(PY) -m synth.glcheck

setup: $(VENV)/.installed gl

demo: setup
	$(VENV)/bin/s2r demo --out $(OUT)

test: setup
	$(VENV)/bin/ruff check synth eval posemodels tests tools benchmarks examples
	PYOPENGL_PLATFORM=egl $(PY) -m pytest -q -p no:cacheprovider --durations=20

# Everything but @pytest.mark.slow (pyproject's markers): under 3 minutes on 2 cores. CI runs `make test`.
test-fast: setup
	$(VENV)/bin/ruff check synth eval posemodels tests tools benchmarks examples
	PYOPENGL_PLATFORM=egl $(PY) -m pytest -q -p no:cacheprovider -m "not slow" --durations=20

lint: setup
	$(VENV)/bin/ruff check synth eval posemodels tests tools benchmarks examples

bench: setup
	PYOPENGL_PLATFORM=egl $(PY) -m benchmarks.bench_generate

# A fresh venv with the newest releases that pyproject admits, then its versions as the new lock.
# Run `make test` afterwards: a lock is only committed once the suite passed with it.
lock:
	rm -rf $(LOCK_VENV) && $(PYTHON) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/pip install -q --upgrade pip
	$(LOCK_VENV)/bin/pip install -q $(TORCH)
	$(LOCK_VENV)/bin/pip install -q -e ".[test,ray]"
	$(LOCK_VENV)/bin/python tools/write_lock.py $(LOCK_VENV)/bin/python $(LOCK)
	rm -rf $(LOCK_VENV)
	@echo "wrote $(LOCK); now run 'make test' before committing it"

# Early warning: the newest release of every dependency, upper bounds and lock ignored (torch stays pinned).
test-latest:
	rm -rf $(LATEST_VENV) && $(PYTHON) -m venv $(LATEST_VENV)
	$(LATEST_VENV)/bin/pip install -q --upgrade pip
	$(LATEST_VENV)/bin/pip install -q $(TORCH)
	$(LATEST_VENV)/bin/pip install -q --upgrade $$($(PYTHON) tools/write_lock.py --unbounded-requirements)
	$(LATEST_VENV)/bin/pip install -q --no-deps -e .
	$(LATEST_VENV)/bin/pip freeze --exclude-editable | grep -i -E "^(numpy|scipy|trimesh|pyrender2|mujoco|opencv|openexr|coacd|manifold3d|ray|torch)=" || true
	$(LATEST_VENV)/bin/ruff check synth eval posemodels tests tools benchmarks examples
	PYOPENGL_PLATFORM=egl $(LATEST_VENV)/bin/python -m pytest -q -p no:cacheprovider

clean:
	rm -rf $(VENV) out .pytest_cache
