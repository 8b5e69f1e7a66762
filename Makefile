# sim2real-pose: setup, demo and tests. See README.md ("Quick start").
#   make demo   set up everything, then run the main job (the built-in demo)
#   make test   set up everything, then run the test suite
VENV   ?= .venv
PYTHON ?= python3
PY      = $(VENV)/bin/python
OUT    ?= out/demo
# System packages for headless OpenGL (EGL through Mesa's software rasteriser; OSMesa as fallback).
GL_PKGS = libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libosmesa6

.PHONY: setup gl demo test lint bench clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch: the pinned CPU build, only when no torch is present (an unpinned torch may pull a multi-GB CUDA build).
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[test,ray]"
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
	$(VENV)/bin/ruff check synth eval posemodels tests
	PYOPENGL_PLATFORM=egl $(PY) -m pytest -q -p no:cacheprovider

lint: setup
	$(VENV)/bin/ruff check synth eval posemodels tests

bench: setup
	PYOPENGL_PLATFORM=egl $(PY) -m synth.bench

clean:
	rm -rf $(VENV) out .pytest_cache
