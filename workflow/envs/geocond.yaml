# The software every rule runs with (for `snakemake --sdm conda`). The default is the project's
# own .venv made by scripts/install.sh, which also installs the apt packages this cannot.
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - torch==2.13.0
      - -r ../../requirements.txt
      - --no-deps
      - -r ../../requirements-nodeps.txt
      - -e ../..
