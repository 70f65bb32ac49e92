# The software every rule uses, for `snakemake --sw-deployment-method conda`.
# The default set-up (`make run`) installs the same pins into .venv instead.
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r ../../requirements.txt
      - -c ../../constraints.txt
      - -e ../..
