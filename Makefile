# nrs_lite — every target sets up .venv first if needed (idempotent: a stamp keyed on pyproject.toml).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
EXTRAS := notebooks,test
STAMP := $(VENV)/.installed-$(shell sha256sum pyproject.toml | cut -c1-16)
# Headless 3D: pyvista through VTK's EGL window (matplotlib needs nothing: notebooks use the inline backend).
export VTK_DEFAULT_OPENGL_WINDOW ?= vtkEGLRenderWindow
# Parallel test workers (pytest-xdist); each worker uses one thread.
JOBS ?= 2

.PHONY: setup browser demo test lab notebooks exercises site lint bench

setup: $(STAMP)

$(STAMP):
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip setuptools wheel
	$(BIN)/python -m pip install -e '.[$(EXTRAS)]'
	@rm -f $(VENV)/.installed-*
	@touch $@

# The main job: the fast fisheye table end to end (synthetic data, training, evaluation, figures)
# -> results/fisheye.{md,json} and figures (results/fast/ when results/fisheye.json is a full table).
# Resumable: finished rows are skipped on a rerun.
# Two rows at a time, one thread each (reproduce --jobs).
demo: setup
	$(BIN)/python -m nrs_lite reproduce --fast --table fisheye --jobs 2

# Headless Chromium for the site's browser test: Debian's chromium + chromium-driver, installed
# here when missing and we may (root with apt-get); otherwise that one test is skipped with a note.
browser:
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; \
	else echo "note: chromium/chromedriver missing: the browser test of 'make site' will be skipped"; fi

test: setup browser
	NRS_FAST=1 OMP_NUM_THREADS=1 $(BIN)/python -m pytest -n $(JOBS) tests

lab: setup
	$(BIN)/python -m nrs_lite.notebook_tools ipynb --out build/notebooks
	$(BIN)/jupyter lab build/notebooks

notebooks: setup
	$(BIN)/python -m nrs_lite.notebook_tools ipynb --out build/notebooks

exercises: setup
	$(BIN)/python -m nrs_lite.notebook_tools exercises --out build/exercises

site: setup
	$(BIN)/python -m nrs_lite.notebook_tools site --out build/site
	@echo "open build/site/index.html"

lint: setup
	$(BIN)/ruff check nrs_lite tests bench data_scripts notebooks

bench: setup
	@for b in bench/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done
