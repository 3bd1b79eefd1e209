# One entry point for users and CI. Every target creates the venv when it is missing.
PYTHON_SYS ?= python3
# Extra pip options for creating the venv, e.g. PyTorch's CPU index (docs/usage.md).
PIP_ARGS   ?=
VENV       := .venv
PY         := $(VENV)/bin/python
STAMP      := $(VENV)/.installed

# Empty: the CLI's default (python -m repro reproduce --help), so each default is said once:
# the paper's methods (repro.schema), 5 seeds, training to the last checkpoint, checkpoints
# 500,1000,3000 and 100 evaluation cases (repro.config.RunConfig), 2 processes.
METHODS       ?=
SEEDS         ?=
EPISODES      ?=
CHECKPOINTS   ?=
EVAL_EPISODES ?=
JOBS          ?=
# $(call opt,--flag,$(VAR)): the flag only when VAR is set.
opt = $(if $(2),$(1) $(2))
# The schema's method lists, for the targets that name them (evaluated when a recipe runs,
# after the venv exists).
PAPER_METHODS    = $(shell $(PY) -c "from repro.schema import PAPER_METHODS as m; print(','.join(m))")
ABLATION_METHODS = $(shell $(PY) -c "from repro.schema import ABLATION_METHODS as m; print(','.join(m))")
# The gradient step of every grid target (repro.agents.update): auto = the fused, compiled
# step where a C++ compiler exists (1.3x the GRU update, 2x the MLP's), else autograd. The
# path each run used is in its manifest (versions.update); a resume refuses another path.
UPDATE        ?= auto
DATA          ?= data
# The task regime. With no PROFILE, make reproduce trains both stage-1 regimes: the paper's
# ROS-Gazebo loop first (data/ros_gazebo), then the ideal task (data/runs). PROFILE=ideal or
# ros_gazebo trains one regime; STAGE=2|3 picks the stage (of both regimes without PROFILE).
# Each regime has its own data directory, which repro reproduce chooses (repro/layout.py:
# data/ros_gazebo, data/ros_gazebo_stage2, data/ideal_stage3, ...; the ideal stage 1 stays in
# data/runs).
PROFILE       ?=
STAGE         ?= 1
REGIME_PROFILES := $(or $(PROFILE),ros_gazebo ideal)
FIGURES       ?= figures
TABLES        ?= paper_tables
# The report and the README quote paper_tables/ and figures/gifs/captions.md: refreshed only
# when the outputs are the committed ones.
REPORT        ?= $(if $(filter paper_tables,$(TABLES)),$(if $(filter figures,$(FIGURES)),REPRODUCTION.md README.md))

export PYTHONHASHSEED = 0

.PHONY: venv reproduce reproduce-all ablations screen robotis-screen obstacles stage2-grid conditions skip-sweep checkpoint-curve figures status test test-ranges unit smoke bench lint clean-venv

venv: $(STAMP)

$(STAMP): requirements.lock requirements-dev.lock pyproject.toml
	test -x $(PY) || $(PYTHON_SYS) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet $(PIP_ARGS) -r requirements.lock -r requirements-dev.lock
	$(PY) -m pip uninstall --quiet --yes repro 2>/dev/null || true  # the old distribution name
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

reproduce: $(STAMP)
	$(foreach p,$(REGIME_PROFILES),$(PY) -m repro reproduce $(call opt,--methods,$(METHODS)) \
	  $(call opt,--num-seeds,$(SEEDS)) $(call opt,--episodes,$(EPISODES)) \
	  $(call opt,--checkpoints,$(CHECKPOINTS)) $(call opt,--eval-episodes,$(EVAL_EPISODES)) \
	  $(call opt,--jobs,$(JOBS)) --data-root $(DATA) --profile $(p) --stage $(STAGE) \
	  --update $(UPDATE) &&) true
	$(MAKE) figures

# Ablations (not in the paper): dropout, history without recurrence, skipping without the
# GRU; the ideal task's grid, into the same data/runs/ (or PROFILE/STAGE's directory).
ABLATIONS ?= $(ABLATION_METHODS)
ablations: $(STAMP)
	$(MAKE) reproduce METHODS=$(ABLATIONS) PROFILE=$(or $(PROFILE),ideal)

# The obstacle stages. The screen (exploratory): the paper's
# methods in the ROS-Gazebo loop on stages 2 and 3, seeds 100-102, 500 episodes; make figures
# writes paper_tables/screen.{md,json} with the stage its fixed rule chooses. make obstacles
# then trains every method (paper + ablations) on that stage into data/ros_gazebo_stage<N>.
SCREEN_SEEDS ?= 100-102
screen: $(STAMP)
	for s in 2 3; do \
	  $(PY) -m repro reproduce $(call opt,--methods,$(METHODS)) --seeds $(SCREEN_SEEDS) \
	    --checkpoints 500 $(call opt,--eval-episodes,$(EVAL_EPISODES)) $(call opt,--jobs,$(JOBS)) \
	    --profile ros_gazebo --stage $$s --update $(UPDATE) \
	    --data $(DATA)/screen/ros_gazebo_stage$$s || exit 1; \
	done
	$(MAKE) figures

# Can we reach the paper's numbers? The paper's methods with the ROBOTIS example's learning
# rule (--learner robotis) in the paper's loop on stage 1, and the reference rules in that task;
# make figures writes paper_tables/robotis_screen.{md,json} with the verdicts of predictions
# fixed before any run (repro/report/robotis.py).
ROBOTIS_SCREEN_SEEDS ?= 200-202
robotis-screen: $(STAMP)
	$(PY) -m repro reproduce $(call opt,--methods,$(METHODS)) --seeds $(ROBOTIS_SCREEN_SEEDS) \
	  --checkpoints 500,1000 $(call opt,--eval-episodes,$(EVAL_EPISODES)) $(call opt,--jobs,$(JOBS)) \
	  --profile ros_gazebo --stage 1 --learner robotis --update $(UPDATE) \
	  --data $(DATA)/robotis_screen
	for rule in heading_rule clearance_rule; do for k in 1 10; do \
	  $(PY) -m repro evaluate --policy $$rule --skip $$k --profile ros_gazebo \
	    --learner robotis $(call opt,--episodes,$(EVAL_EPISODES)) \
	    --out $(DATA)/robotis_screen/baselines/$${rule}_skip$$k.csv || exit 1; \
	done; done
	$(MAKE) figures

# The stage the committed screen chose (a shell command substitution, for recipes).
CHOSEN_STAGE = $$($(PY) -c "import json; print(json.load(open('$(TABLES)/screen.json'))['chosen_stage'])")
obstacles: $(STAMP)
	test -f $(TABLES)/screen.json || { echo "no $(TABLES)/screen.json: run make screen" >&2; exit 2; }
	$(MAKE) reproduce METHODS=$(PAPER_METHODS),$(ABLATIONS) PROFILE=ros_gazebo \
	  STAGE=$(CHOSEN_STAGE)

# The confirmatory grid on stage 2 of the paper's loop (fixed before any of its runs, see
# REPRODUCTION.md): the paper's methods with seeds 0-9, the ablations with seeds 0-4, 3000
# episodes, into data/ros_gazebo_stage2. Resumable like reproduce.
STAGE2_SEEDS ?= 10
stage2-grid: $(STAMP)
	$(MAKE) reproduce METHODS=$(PAPER_METHODS) PROFILE=ros_gazebo STAGE=2 \
	  SEEDS=$(STAGE2_SEEDS) CHECKPOINTS=500,1000,3000
	$(MAKE) reproduce METHODS=$(ABLATIONS) PROFILE=ros_gazebo STAGE=2 CHECKPOINTS=500,1000,3000

# Every grid of the report, in its order, then the conditions sweep
# and the figures (the supplementary skip-sweep and checkpoint-curve are not included): both stage-1 regimes (paper methods), the ablations in the ideal task, the screen,
# the chosen obstacle stage (6 methods), the stage-2 confirmatory grid, the ROBOTIS screen,
# the conditions sweep. Resumable: rerun until done.
# About 16 h on 2 cores before the stage-2 grid, which took about 11 h (docs/speed.md: the
# measured grid times).
reproduce-all: $(STAMP)
	$(MAKE) reproduce
	$(MAKE) ablations
	$(MAKE) screen
	$(MAKE) obstacles
	$(MAKE) stage2-grid
	$(MAKE) robotis-screen
	$(MAKE) conditions

# Evaluation only: every finished run (at its last checkpoint) and the heading rule under the
# fixed list of conditions (repro/conditions.py); cached, so a rerun adds only what is missing.
conditions: $(STAMP)
	$(PY) -m repro conditions --data $(DATA) $(call opt,--eval-episodes,$(EVAL_EPISODES)) \
	  $(call opt,--jobs,$(JOBS))
	$(MAKE) figures

# Supplementary (not in the paper): the GRU-DQN with other skip lengths (configs/), trained
# for 1000 episodes in the confirmatory obstacle regime (the stage paper_tables/
# screen.json chose, in the ROS-Gazebo loop), compared at 1000 with
# that grid's skip 1 and 10 (repro/report/sweep.py). Resumable like reproduce.
SWEEP_SKIPS    ?= 2 5
SWEEP_EPISODES ?= 1000
skip-sweep: $(STAMP)
	test -f $(TABLES)/screen.json || { echo "no $(TABLES)/screen.json: run make screen" >&2; exit 2; }
	stage=$(CHOSEN_STAGE); test -n "$$stage" || exit 2; \
	grid=$(DATA)/ros_gazebo_stage$$stage; test -d $$grid/runs || { echo "no $$grid/runs:" \
	  "the sweep is compared with that grid's skip 1 and 10: run make obstacles first" >&2; exit 2; }; \
	for k in $(SWEEP_SKIPS); do \
	  test -f configs/action_skip_$$k.json || { echo "no configs/action_skip_$$k.json" >&2; exit 2; }; \
	  $(PY) -m repro reproduce --methods dqn_gru_skip --config configs/action_skip_$$k.json \
	    $(call opt,--num-seeds,$(SEEDS)) --checkpoints $(SWEEP_EPISODES) \
	    $(call opt,--eval-episodes,$(EVAL_EPISODES)) --profile ros_gazebo --stage $$stage \
	    $(call opt,--jobs,$(JOBS)) --update $(UPDATE) \
	    --data $(DATA)/ros_gazebo_stage$$stage/supplementary/skip_sweep/skip$$k || exit 1; \
	done
	$(MAKE) figures

# Supplementary: runs of the main grid trained again with an evaluation every 100 episodes
# (default: the 5 DQN seeds; seed 4's greedy policy failed at 3000). Training does not depend
# on the checkpoints, so episodes.csv and eval_500/1000/3000.csv equal the main grid's (tested).
CURVE_METHOD ?= dqn
CURVE_SEEDS  ?= 0-4
checkpoint-curve: $(STAMP)
	$(PY) -m repro reproduce --methods $(CURVE_METHOD) --seeds $(CURVE_SEEDS) \
	  --checkpoints $(shell seq -s, 100 100 3000) $(call opt,--eval-episodes,$(EVAL_EPISODES)) \
	  $(call opt,--jobs,$(JOBS)) --update $(UPDATE) \
	  --data $(DATA)/supplementary/$(CURVE_METHOD)_checkpoints
	$(MAKE) figures

# Where every grid under $(DATA) stands: runs done, episodes, wall time, time left (read-only).
status: $(STAMP)
	$(PY) -m repro status --data $(DATA)

figures: $(STAMP)
	$(PY) -m repro figures --data $(DATA) --figures $(FIGURES) --tables $(TABLES) \
	  $(foreach r,$(REPORT),--report $(r))

# The README's test command: unit tests, then the reduced end-to-end pipeline.
test: $(STAMP)
	$(PY) -m pytest -q
	$(MAKE) smoke

unit: $(STAMP)
	$(PY) -m pytest -q

# The dependency ranges at both ends (two fresh venvs from the package index, several GB).
test-ranges: $(STAMP)
	REPRO_TEST_RANGES=1 $(PY) -m pytest -q -s -m ranges tests/test_dependency_ranges.py

smoke: $(STAMP)
	$(PY) -m repro smoke

bench: $(STAMP)
	$(PY) -m pytest benchmarks -q -s --benchmark-enable -p no:cacheprovider -o python_files="bench_*.py"

lint: $(STAMP)
	$(VENV)/bin/ruff check repro tests benchmarks
	$(VENV)/bin/ruff format --check repro tests benchmarks

clean-venv:
	rm -rf $(VENV)

# README's animations: evaluation case 0 of each paper method after 3000 episodes (seed 0),
# from the committed checkpoints, as GIFs under figures/gifs/ (repro/report/gifs.py names
# them). Their captions, figures/gifs/captions.md, are written by make figures from the same
# evaluation rows; tests/test_committed_results.py checks each GIF against data/.
.PHONY: gifs
GIF_METHODS ?= dqn dqn_gru dqn_gru_skip
gifs: $(STAMP)
	for m in $(GIF_METHODS); do \
	  $(PY) -m repro record --run $(DATA)/runs/$$m/seed0 --checkpoint 3000 --case 0 \
	    --out $(FIGURES)/gifs/$$m.gif || exit 1; \
	done
