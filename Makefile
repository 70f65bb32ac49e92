# headfit: the two commands of the setup contract are `make run` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.headfit-installed
CORES ?= 2
# `make run` is the demo: its settings (config/demo/) go over config/config.yaml's
DEMO := --configfile config/demo/config.yaml
# Keep BLAS/OpenMP from oversubscribing the cores Snakemake hands out.
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1
export PATH := $(abspath $(BIN)):$(PATH)

.PHONY: all venv viewer sysdeps run report test test-slow test-browser test-slurm lint bench bench-report bench-cohort clean

all: run

sysdeps:
	@bash scripts/system-deps.sh

$(STAMP): requirements.txt constraints.txt pyproject.toml
	@bash scripts/system-deps.sh
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt -c constraints.txt
	$(BIN)/python -m pip install --quiet -e . -c constraints.txt
	$(BIN)/python -c "import open3d, pycolmap, pymeshlab, dlib, cv2, pyrealsense2" \
	  || { echo "headfit: the installed packages do not import (see above)"; exit 1; }
	@touch $@

venv: $(STAMP)

# The report's 3D viewer: three.js from the npm registry (versions pinned in
# viewer/package-lock.json), bundled with esbuild into one script that each video's
# page inlines, so the report opens offline.
VIEWER_JS := headfit/data/viewer/viewer.js
$(VIEWER_JS): viewer/package.json viewer/package-lock.json viewer/src/main.js
	@bash scripts/node-deps.sh
	cd viewer && npm ci --no-audit --no-fund --loglevel=error && npm run --silent build

viewer: $(VIEWER_JS)

run: $(STAMP) $(VIEWER_JS)
	@bash scripts/system-deps.sh
	@# The tables are built even when a video fails (the workflow's onerror handler);
	@# print them either way, then exit with the workflow's status.
	$(BIN)/snakemake --profile profiles/default --cores $(CORES) $(DEMO); status=$$?; \
	  if [ $$status -eq 0 ]; then $(BIN)/snakemake $(DEMO) --report results/report.html >/dev/null 2>&1 \
	    && echo "report: results/report.html"; \
	  elif [ -f results/tables/finished_samples.tsv ]; then \
	    $(BIN)/snakemake $(DEMO) --report results/report.html \
	      --config samples=results/tables/finished_samples.tsv >/dev/null 2>&1 \
	    && echo "report (finished videos; the failed ones are in its tables): results/report.html"; fi; \
	  if [ -f results/tables/tables.md ]; then echo; cat results/tables/tables.md; fi; \
	  exit $$status

report: $(STAMP) $(VIEWER_JS)
	$(BIN)/snakemake $(DEMO) --report results/report.html

test: $(STAMP) $(VIEWER_JS)
	@bash scripts/system-deps.sh
	@bash scripts/browser-deps.sh
	$(BIN)/python -m pytest -q

# The report pages in headless Chromium (Debian's chromium, installed when missing).
test-browser: $(STAMP) $(VIEWER_JS)
	@bash scripts/browser-deps.sh
	$(BIN)/python -m pytest -q -m browser

test-slow: $(STAMP)
	@# pytest exits 5 when no test carries the marker yet
	$(BIN)/python -m pytest -q -m slow; rc=$$?; [ $$rc -eq 5 ] && echo "no slow tests yet" && exit 0; exit $$rc

# A single-node SLURM cluster on this machine (Debian's slurm-wlm and munge, installed
# when missing), the workflow through the SLURM executor, then the cluster stopped.
test-slurm: $(STAMP)
	@bash scripts/slurm-local.sh start
	$(BIN)/python -m pytest -q -m slurm; rc=$$?; bash scripts/slurm-local.sh stop; exit $$rc

lint: $(STAMP)
	$(BIN)/ruff check headfit tests benchmarks
	$(BIN)/snakefmt --check Snakefile workflow/rules
	$(BIN)/snakemake --lint --cores 1 $(DEMO)

# The paper's tables on the benchmark cohort (config/bench/: 10 videos at 250 frames
# and 1080p; about two hours here), into results/bench_cohort/.
bench-cohort: $(STAMP)
	$(BIN)/snakemake --profile profiles/default --cores $(CORES) --configfile config/bench/config.yaml; \
	  status=$$?; cat results/bench_cohort/tables/tables.md 2>/dev/null; exit $$status

bench: $(STAMP)
	@mkdir -p results/bench
	@failed=""; for b in benchmarks/bench_*.py; do echo "== $$b"; \
	  $(BIN)/python $$b --out results/bench || failed="$$failed $$b"; done; \
	  $(BIN)/python benchmarks/report.py; \
	  if [ -n "$$failed" ]; then echo "benchmarks that failed:$$failed"; exit 1; fi

# docs/benchmarks.md again from the records in results/bench (no benchmark runs)
bench-report: $(STAMP)
	$(BIN)/python benchmarks/report.py

clean:
	rm -rf results .snakemake
