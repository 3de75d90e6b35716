# Conda route: conda env create -f environment.yml && conda activate meshae
# The package list lives in pyproject.toml only; this file installs exactly that through pip
# (tests/test_repository.py fails if the two drift apart).
name: meshae
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -e .[dev]
