# Every target that needs the environment depends on .venv/.installed, so a fresh clone needs no
# separate step. The stamp is keyed on pyproject.toml: nothing changed, nothing reinstalled.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PROFILE ?= local
PYTEST_ARGS ?=
# One pytest worker per core; a module's slow tests stay on one worker, and the slow groups are
# handed out before the fast tests, in the order tests/conftest.py gives them (not by their size).
XDIST := -n auto --dist loadgroup --no-loadscope-reorder
export MUJOCO_GL ?= egl

.PHONY: install lint check test plan rehearsal bench bench-render bench-reward bench-train bench-tdmpc gpu-wheels cleanrl-deps contact-sheet clean-venv table1 table2 figure3 table3 prompts ablations tables pocket pocket-eval pocket-table pocket-2x pocket-walker2d pocket-dog pocket-dog-2x pocket-dog-4x pocket-dog-raw hopper-1m

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip setuptools wheel
	$(PY) -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

# The linter (its rules: pyproject.toml), which CI runs before the tests.
lint: $(STAMP)
	$(VENV)/bin/ruff check .

# Between edits: the linter and the tests not marked slow (nothing that starts Ray, trains, spawns
# processes or builds a full-size model), spread over one pytest-xdist worker per core. `make test`
# runs every test.
check: lint
	$(PY) -m pytest -q -m "not slow" $(XDIST) $(PYTEST_ARGS)

test: $(STAMP)
	$(PY) -m pytest $(XDIST) $(PYTEST_ARGS)

# What every sweep costs under the paper profile on a GPU cluster (frames, FLOPs, memory per
# service, GPU-hours, wall-clock): GPUS and CARD name the cluster. Runs nothing.
GPUS ?= 8
CARD ?= h100
plan: $(STAMP)
	$(PY) -m study plan sweeps/*.yaml --profile paper --gpus $(GPUS) --card $(CARD) --out results/paper/plan.md

# The paper profile end to end (every paper sweep, its full trial grid) on a local multi-node Ray
# cluster bound to 127.0.0.1, with stand-in weights at the paper's model ids and a small budget:
# results/rehearsal/README.md says what ran where.
rehearsal: $(STAMP)
	$(PY) -m study rehearse

# The paper's tables: run the sweep (resumable: finished trials are not rerun), then aggregate
# results/$(PROFILE)/<table>.md and .csv. PROFILE=paper for the real budgets and weights.
table1: $(STAMP)
	$(PY) -m study run sweeps/table1.yaml --profile $(PROFILE)
	$(PY) -m study table table1 --profile $(PROFILE)

table2: $(STAMP)
	$(PY) -m study run sweeps/table2.yaml --profile $(PROFILE)
	$(PY) -m study table table2 --profile $(PROFILE)

# The paper's Figure 3 view: Table 2's CLIP-SimPol and TADPol rewards over one Walker2d
# trajectory (its TADPol policy when that trial has run), several source-noise draws.
figure3: $(STAMP)
	$(PY) -m study figure3 --profile $(PROFILE)

prompts: $(STAMP)
	$(PY) -m study run sweeps/prompts.yaml --profile $(PROFILE)
	$(PY) -m study table prompts --profile $(PROFILE)

table3: $(STAMP)
	$(PY) -m study run sweeps/table3.yaml --profile $(PROFILE)
	$(PY) -m study table table3 --profile $(PROFILE)

ABLATIONS := variance-penalty noise-level resampling aux-velocity

ablations: $(STAMP)
	for sweep in $(ABLATIONS); do \
	  $(PY) -m study run sweeps/$$sweep.yaml --profile $(PROFILE) && \
	  $(PY) -m study table $$sweep --profile $(PROFILE) || exit 1; \
	done

# The long check of the agent itself: RPO on Hopper's own reward for 1M steps (two seeds,
# 16 minutes on 2 cores), beside CleanRL's PPO and RPO results.
hopper-1m: $(STAMP)
	$(PY) -m study run sweeps/hopper-1m.yaml --profile $(PROFILE)
	$(PY) -m study table hopper-1m --profile $(PROFILE)

tables: table1 table2 figure3 table3 prompts ablations pocket-table

# Pocket models (tadpol/rewards/pocket): `make pocket` remakes every committed model with the
# command its card records (models/pocket/*/pocket.json; about 10-25 minutes each on 2 cores);
# `make pocket-eval` scores them on held-out frames (results/local/pocket_eval_*.md, about 45 minutes on
# 2 cores); `make pocket-table` trains RPO on them alone
# (the miniature of Table 1 and of the prompt study; about an hour on 2 cores).
POCKET_ENVS ?= hopper walker2d dog-stand
# Each env's evaluation settings, those its committed results/local/pocket_eval_<env>.md records.
POCKET_EVAL_hopper := --threads 2
POCKET_EVAL_walker2d := --threads 1 --frames 2000 --per-caption 300
POCKET_EVAL_dog-stand := --frames 3000 --per-caption 300 --noise-levels 450 --noise-draws 1 4 --threads 1
# The dog again on four times the held-out frames (one noise draw): intervals half as wide.
POCKET_EVAL_dog-stand_12k := --frames 12000 --per-caption 600 --noise-levels 450 --noise-draws 1 --threads 2

pocket: $(STAMP)
	for card in models/pocket/*/pocket.json; do \
	  cmd=$$($(PY) -c "import json, sys; print(json.load(open(sys.argv[1]))['command'])" $$card); \
	  echo "$$cmd --overwrite"; $(VENV)/bin/$$cmd --overwrite || exit 1; \
	done

pocket-eval: $(STAMP)
	$(foreach env,$(POCKET_ENVS),$(PY) benchmarks/pocket_eval.py --env $(env) $(POCKET_EVAL_$(env)) \
	  --out results/local/pocket_eval_$(env).md &&) true
	$(PY) benchmarks/pocket_eval.py --env dog-stand $(POCKET_EVAL_dog-stand_12k) --out results/local/pocket_eval_dog-stand_12k.md

pocket-table: $(STAMP)
	$(PY) -m study run sweeps/pocket.yaml --profile $(PROFILE)
	$(PY) -m study table pocket --profile $(PROFILE)

# The text-reward rows of pocket-table at twice its budget (131 min on 2 cores, about 30 of them shared
# with other work): every seed's direction.
pocket-2x: $(STAMP)
	$(PY) -m study run sweeps/pocket-2x.yaml --profile $(PROFILE)
	$(PY) -m study table pocket-2x --profile $(PROFILE)

# The same on Walker2d with its pocket model (contrastive reward; 66 min on 2 cores): forward vs backward.
pocket-walker2d: $(STAMP)
	$(PY) -m study run sweeps/pocket-walker2d.yaml --profile $(PROFILE)
	$(PY) -m study table pocket-walker2d --profile $(PROFILE)

# The dog in miniature: TD-MPC on dog-stand from the dog's pocket model, three posture prompts,
# two seeds, beside dog-stand's own reward and a random policy; the posture each prompt's agents held.
pocket-dog: $(STAMP)
	$(PY) -m study run sweeps/pocket-dog.yaml --profile $(PROFILE)
	$(PY) -m study table pocket-dog --profile $(PROFILE)

# Its standing and hind-legs prompts at twice the budget (19 to 45 minutes on 2 cores).
pocket-dog-2x: $(STAMP)
	$(PY) -m study run sweeps/pocket-dog-2x.yaml --profile $(PROFILE)
	$(PY) -m study table pocket-dog-2x --profile $(PROFILE)

# The environment reward against "a dog standing" at four times the budget (22 minutes on 2 cores).
pocket-dog-4x: $(STAMP)
	$(PY) -m study run sweeps/pocket-dog-4x.yaml --profile $(PROFILE)
	$(PY) -m study table pocket-dog-4x --profile $(PROFILE)

# Its grid with the paper's raw reward form in place of the contrastive one.
pocket-dog-raw: $(STAMP)
	$(PY) -m study run sweeps/pocket-dog-raw.yaml --profile $(PROFILE)
	$(PY) -m study table pocket-dog-raw --profile $(PROFILE)

# Every env rendered into one labelled sheet.
contact-sheet: $(STAMP)
	$(PY) -m tadpol.cli render all --size 128 --out results/$(PROFILE)/envs.png

bench: bench-render bench-reward bench-train bench-tdmpc

bench-render: $(STAMP)
	$(PY) benchmarks/render_speed.py --out results/$(PROFILE)/bench_render.md

# CLEANRL_SCRIPT=path/to/cleanrl/rpo_continuous_action.py (a clone of github.com/vwxyzjn/cleanrl)
# adds CleanRL's own script as shipped beside our rows; it needs `make cleanrl-deps` first.
bench-train: $(STAMP)
	$(PY) benchmarks/train_speed.py --out results/$(PROFILE)/bench_train.md \
	    $(if $(CLEANRL_SCRIPT),--cleanrl-script $(CLEANRL_SCRIPT))

# gymnasium 0.29 (CleanRL's script needs its wrappers' old signatures) and CleanRL's other imports,
# in a folder put first on that script's PYTHONPATH only; numpy, pillow and the rest come from the
# venv, whose torch and mujoco are built against them. (pip then says tadpol requires gymnasium
# 1.2.2: it does, in the venv, which this leaves untouched.)
CLEANRL_DEPS := .cleanrl-deps
cleanrl-deps: $(STAMP)
	rm -rf $(CLEANRL_DEPS)
	$(PY) -m pip install -q --target $(CLEANRL_DEPS) gymnasium==0.29.1 tyro tensorboard
	cd $(CLEANRL_DEPS) && rm -rf numpy* PIL pillow* setuptools* _distutils_hack distutils-precedence.pth \
	    typing_extensions* packaging*

bench-tdmpc: $(STAMP)
	$(PY) benchmarks/tdmpc_speed.py --out results/$(PROFILE)/bench_tdmpc.md

# The wheels a CUDA machine without network access needs for benchmarks/gpu_reward_bench.sh.
gpu-wheels: $(STAMP)
	$(PY) benchmarks/gpu_wheels.py --out .wheels

bench-reward: $(STAMP)
	$(PY) benchmarks/reward_service.py --out results/$(PROFILE)/bench_reward_service.md

clean-venv:
	rm -rf $(VENV)
