# DiSA-IQL zoo. `make test` and `make demo` set up .venv/ on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
WARM_IMPORTS := import disa_iql.train.app, disa_iql.reproduce.app, disa_iql.data.app, \
	disa_iql.data.info, disa_iql.behavior.__main__, envs.demo, pytest, xdist, matplotlib.pyplot, \
	hydra_plugins.hydra_joblib_launcher.joblib_launcher, joblib.externals.loky, wandb, \
	rliable.metrics, minari

.PHONY: install test test-all test-mutations lint format bench demo demo-scripted clean

# --no-compile: pip would compile every one of the 14 000 Python files of the environment, one
# at a time (80 s on a 2-core machine); the last line imports what the apps and the tests use
# and so writes the bytecode of those 3 000 files only (15 s; also where
# PYTHONDONTWRITEBYTECODE is set, which would otherwise make every process compile them again)
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --no-compile torch==2.13.0
	$(PY) -m pip install --quiet --no-compile -e ".[dev]"
	$(PY) -c "import sys; sys.dont_write_bytecode = False; $(WARM_IMPORTS)"
	touch $(STAMP)

install: $(STAMP)  ## create .venv/ and install the project with dev extras

# test workers (pytest-xdist): one per core by default; TEST_JOBS=0 runs in this process
TEST_JOBS ?= auto

test: $(STAMP)  ## the fast tier: every module, a tiny end-to-end run of each CLI (slow tests excluded)
	$(PY) -m pytest -q -n $(TEST_JOBS)

test-all: $(STAMP)  ## the full suite (= CI): the fast tier and the slow tests
	$(PY) -m pytest -q -n $(TEST_JOBS) -m "not mutation"

test-mutations: $(STAMP)  ## the fast tier must fail on each of four faults applied to a scratch copy
	$(PY) -m pytest -q -m mutation tests/test_fast_tier_mutations.py

lint: $(STAMP)  ## ruff, and the import layering (import-linter: [tool.importlinter] in pyproject.toml)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports --no-cache --no-logo

format: $(STAMP)
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

bench: $(STAMP)  ## benchmark tables (see BENCHMARKS.md)
	$(PY) benchmarks/bench_env.py
	$(PY) benchmarks/bench_losses.py
	$(PY) benchmarks/bench_stacking.py
	$(PY) benchmarks/bench_stacked_training.py
	$(PY) benchmarks/bench_grid.py
	@if [ -d data/in_dist ]; then $(PY) benchmarks/bench_train.py --dataset data/in_dist; fi

demo: $(STAMP)  ## the main job, small: datasets, BC/IQL/DiSA-IQL, both goal sets -> outputs/demo/
	$(PY) -m disa_iql.reproduce profile=demo runs_dir=outputs/demo/runs $(ARGS)

demo-scripted: $(STAMP)  ## the scripted controller on a few goals -> outputs/scripted/
	$(PY) -m envs.demo

.PHONY: behavior datasets datasets-quality data-info
behavior: $(STAMP)  ## retrain the behaviour policy (SAC + BER) -> checkpoints/behavior/ (ARGS=...)
	$(PY) -m disa_iql.behavior export_dir=checkpoints/behavior $(ARGS)

datasets: $(STAMP)  ## behaviour-policy rollouts -> data/in_dist, data/ood (ARGS=behavior_source=scripted ...)
	$(PY) -m disa_iql.data generate --multirun dataset=in_dist,ood $(ARGS)

# D4RL's medium, medium-replay and medium-expert qualities (conf/quality/) of three datasets ->
# data/<dataset>-medium, -medium-replay, -medium-expert; needs the medium checkpoint and replay
# at checkpoints/behavior/medium (python -m disa_iql.behavior behavior=sac_ber_medium
# export_dir=checkpoints/behavior/medium)
datasets-quality: $(STAMP)  ## medium / medium-replay / medium-expert datasets of in_dist, ood, quarter (ARGS=...)
	$(PY) -m disa_iql.data generate --multirun dataset=in_dist,ood,quarter \
		quality=medium,medium_replay,medium_expert $(ARGS)

# the datasets of each region that exist, data/<region>[-<quality>]: one region's one dataset
# gets its summary and goal-coverage PNG, several the comparison table and a returns figure too
DATA_REGIONS := in_dist ood quarter radial
DATA_QUALITIES := -medium -medium-replay -medium-expert
data-info: $(STAMP)  ## per quality: summary, goal-coverage PNGs, comparison table, returns figure of data/<region>[-<quality>]
	@for region in $(DATA_REGIONS); do \
		paths=""; \
		for dir in data/$$region $(addprefix data/$$region,$(DATA_QUALITIES)); do \
			if [ -d $$dir ]; then paths="$$paths $$dir"; fi; \
		done; \
		if [ -n "$$paths" ]; then \
			echo "+ $(PY) -m disa_iql.data info$$paths"; \
			$(PY) -m disa_iql.data info $$paths || exit 1; \
		fi; \
	done

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache .ruff_cache

.PHONY: train multirun
train: $(STAMP)  ## one offline run; resumes if killed (ARGS=algo=iql task=ood seed=1 ...) -> runs/train/
	$(PY) -m disa_iql.train $(ARGS)

multirun: $(STAMP)  ## DiSA-IQL penalties x 3 seeds in parallel (joblib) -> multirun/train/<experiment>/summary.md
	$(PY) -m disa_iql.train -m penalty=count,tv,kl,chi2,wasserstein seed=0,1,2 $(ARGS)

.PHONY: study reproduce-tables ablate-penalties ablate-baselines attribute shifts precision quality
PROFILE ?= default
STUDY ?= tables
study: $(STAMP)  ## any registered study (docs/studies.md) -> results/<study>/REPORT.md (STUDY=..., PROFILE=...)
	$(PY) -m disa_iql.reproduce profile=$(PROFILE) study=$(STUDY) $(ARGS)

reproduce-tables: $(STAMP)  ## Tables I and II + figures -> results/tables/REPORT.md (PROFILE=default|smoke|paper)
	$(PY) -m disa_iql.reproduce profile=$(PROFILE) study=tables $(ARGS)

ablate-penalties: $(STAMP)  ## every penalty x seeds on ood, the penalty scale -> results/ablation/REPORT.md (PROFILE=...)
	$(PY) -m disa_iql.reproduce profile=$(PROFILE) study=ablation $(ARGS)

attribute: $(STAMP)  ## IQL and DiSA-IQL under the authors' protocol, switch by switch -> results/attribution/REPORT.md
	$(PY) -m disa_iql.reproduce profile=$(PROFILE) study=attribution $(ARGS)

shifts: $(STAMP)  ## every algorithm on in_dist, ood, quarter, radial: seen vs unseen goals -> results/shifts/REPORT.md
	$(PY) -m disa_iql.reproduce profile=$(PROFILE) study=shifts $(ARGS)

ablate-baselines: $(STAMP)  ## BC/IQL policy head x preprocessing variants -> results/baselines/REPORT.md (PROFILE=...)
	$(PY) -m disa_iql.reproduce profile=$(PROFILE) study=baselines $(ARGS)

quality: $(STAMP)  ## BC, TD3+BC, IQL, DiSA-IQL (count, ensemble) on expert/medium/medium-replay/medium-expert data -> results/quality/REPORT.md
	$(PY) -m disa_iql.reproduce profile=$(PROFILE) study=quality $(ARGS)

precision: $(STAMP)  ## BC/IQL/DiSA-IQL in bf16 beside fp32 -> results/precision/REPORT.md (PROFILE=...)
	$(PY) -m disa_iql.reproduce profile=$(PROFILE) study=precision $(ARGS)

.PHONY: crosscheck
CROSSCHECK_VENV := .venv-crosscheck
$(CROSSCHECK_VENV)/.installed:  # a separate venv: d3rlpy is never a dependency of the project
	@if ! $(CROSSCHECK_VENV)/bin/python -c "import d3rlpy" 2>/dev/null; then \
		$(PYTHON) -m venv $(CROSSCHECK_VENV) && \
		$(CROSSCHECK_VENV)/bin/pip install --quiet torch==2.13.0 d3rlpy==2.8.1; \
	fi
	touch $@

# CROSSCHECK=crosscheck_quality: BC, IQL, TD3+BC on the medium-replay data (conf/study/crosscheck_*.yaml)
CROSSCHECK ?= crosscheck
crosscheck: $(STAMP) $(CROSSCHECK_VENV)/.installed  ## d3rlpy BC/IQL (CQL: ARGS='study.algos=[bc,iql,cql]') vs ours -> results/crosscheck/REPORT.md
	$(PY) -m disa_iql.reproduce profile=$(PROFILE) study=$(CROSSCHECK) $(ARGS)

.PHONY: test-ray test-minari
RAY_VENV := .venv-ray
# a separate venv: the ray extra pins cloudpickle 2.2.1 and joblib < 1.6 (see pyproject.toml)
$(RAY_VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(RAY_VENV)
	$(RAY_VENV)/bin/pip install --quiet --upgrade pip
	$(RAY_VENV)/bin/pip install --quiet torch==2.13.0
	$(RAY_VENV)/bin/pip install --quiet -e ".[dev,ray]"
	$(RAY_VENV)/bin/pip check
	touch $@

test-ray: $(RAY_VENV)/.installed  ## Ray launcher: a 2-job ray_local smoke multirun, in .venv-ray/
	$(RAY_VENV)/bin/python -m pytest -q tests/test_ray_launcher.py tests/test_train_cli.py -k ray

test-minari: $(STAMP)  ## Minari export / import: round trip, minari and TorchRL readers
	$(PY) -m pytest -q tests/test_minari.py
