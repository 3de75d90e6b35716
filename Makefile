# meshae: two commands on a fresh machine with Python >= 3.11.
#   make run    execute every notebook (full sizes, two at a time), outputs written back into notebooks/
#   make test   ruff, the unit tests and every notebook (pytest --nbmake) in fast mode
# Both create .venv and install the project into it the first time.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.meshae-installed
KERNEL := meshae
BUILD  := build
NOTEBOOKS := $(sort $(wildcard notebooks/[0-9][0-9]_*.ipynb))

.PHONY: install run test test-portable lint unit notebooks assignments grade clean

$(PY):
	@$(PYTHON) -c 'import sys; sys.exit(None if sys.version_info >= (3, 11) else "meshae needs Python >= 3.11, found " + sys.version.split()[0])'
	$(PYTHON) -m venv $(VENV)

# Reinstall when the dependency list changes. The kernel is registered inside the venv
# (--sys-prefix) under its own name, so notebooks never run on some other Python's kernel.
$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	$(PY) -m ipykernel install --sys-prefix --name $(KERNEL) --display-name "Python (meshae)"
	@touch $(STAMP)

install: $(STAMP)

lint: install
	$(PY) -m ruff check .

# One pytest run for unit tests and notebooks, so CI reads one closing line. Two workers (pytest-xdist), one
# test file or notebook each at a time: much of a notebook's time is single-threaded Python between JAX's
# multithreaded products, so two workers on two cores finish sooner than one process. The files go out longest
# first (SLOW_FIRST, then the rest in collection order; pytest skips a path given twice), so that the run does
# not end with one worker alone on a long notebook (xdist's default order, most tests per file first, puts every
# notebook last).
SLOW_FIRST := notebooks/09_evaluation.ipynb notebooks/10_control_points.ipynb notebooks/06_training.ipynb \
	tests/test_cli.py tests/test_train.py tests/test_one_core.py tests/test_assignments.py tests/test_control.py
test: lint
	MESHAE_FAST=1 $(PY) -m pytest $(SLOW_FIRST) notebooks tests --nbmake --nbmake-kernel=$(KERNEL) --nbmake-timeout=600 -p no:cacheprovider -n 2 --dist loadfile --no-loadscope-reorder

# The suite as other processors run it: XLA compiled for AVX2 only and for SSE4.2 only (what a machine without
# AVX-512, or an older one, gets), then pinned to one core (XLA's thread pools split products by the usable
# cores). Float32 rounding differs in each; a tolerance that holds on one machine only fails here.
PORTABLE := $(SLOW_FIRST) notebooks tests --nbmake --nbmake-kernel=$(KERNEL) --nbmake-timeout=900 \
	-p no:cacheprovider -q
test-portable: lint
	MESHAE_FAST=1 XLA_FLAGS=--xla_cpu_max_isa=AVX2 $(PY) -m pytest $(PORTABLE) -n 2 --dist loadfile --no-loadscope-reorder
	MESHAE_FAST=1 XLA_FLAGS=--xla_cpu_max_isa=SSE4_2 $(PY) -m pytest $(PORTABLE) -n 2 --dist loadfile --no-loadscope-reorder
	MESHAE_FAST=1 taskset -c 0 $(PY) -m pytest $(PORTABLE)

unit: install
	MESHAE_FAST=1 $(PY) -m pytest tests

notebooks: install
	MESHAE_FAST=1 $(PY) -m pytest notebooks --nbmake --nbmake-kernel=$(KERNEL) --nbmake-timeout=600

# Execute every notebook at full size and write it back with its outputs, so that a reader sees every figure
# without running anything (each output stamped with its cell's source; tests/test_repository.py fails on a stale
# one). Two at a time, the longest first (as for the tests), 08 after the 07 whose model it loads.
# `make run NOTEBOOKS=notebooks/06_training.ipynb` re-runs one.
RUN_FIRST := $(filter $(NOTEBOOKS),notebooks/09_evaluation.ipynb notebooks/07_component_analysis.ipynb \
	notebooks/06_training.ipynb notebooks/10_control_points.ipynb)
run: install
	$(PY) -m meshae.course.outputs run --jobs 2 $(RUN_FIRST) $(filter-out $(RUN_FIRST),$(NOTEBOOKS))

# Student notebooks from notebooks/ into assignments/, by nbgrader generate_assignment (solution regions blanked,
# outputs cleared, graded cells locked).
assignments: install
	rm -rf assignments
	$(PY) -m meshae.course.assignments --out assignments notebooks

# Grade a folder of submissions, one sub-folder per student, by nbgrader autograde: make grade SUBMISSIONS=folder
# (writes grades.json and nbgrader's grades.csv; the course with the autograded notebooks stays in build/grading).
SUBMISSIONS ?= submissions
grade: install
	rm -rf $(BUILD)/grading
	$(PY) -m meshae.course.grade $(SUBMISSIONS) --course $(BUILD)/grading --csv grades.csv > grades.json; status=$$?; \
	  echo "grades.json and grades.csv written (exit status $$status)"; [ $$status -ne 2 ]

clean:
	rm -rf $(BUILD) .pytest_cache .ruff_cache
