# Only used with `snakemake --use-conda`; plain runs use the active venv (scripts/setup).
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - mpich
  - pip:
      - -e ../..
