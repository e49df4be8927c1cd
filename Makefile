# vtp — `make help` lists the targets. Every target creates the environment it needs (.venv).
SHELL := /bin/bash
PY ?= python3.11
VENV := .venv
VTP := $(VENV)/bin/vtp
DATA ?= data/small
EPOCHS ?= 20
LATENT ?= 64

.DEFAULT_GOAL := help
.PHONY: help install test-deps lint test test-slow docs data data-small data-control data-x2 data-x4 data-x8 data-control-x4 data-finger12 floor data-oracle budget control control-x4 control-loop data-curve baselines preview fit-proprio fit-vision-prop fit-vision-prop-flow \
        demo analyze sweep-grid sweep-grid-small paper-scale sweep-tune report bench tensorboard clean

help: ## list the targets
	@grep -E '^[a-zA-Z0-9_-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*?## "}; {printf "  \033[36m%-22s\033[0m %s\n", $$1, $$2}'

# pip quiet, and its build's setuptools output (the editable-install notice) quieter still: -qq keeps errors
PIP := $(VENV)/bin/pip --disable-pip-version-check --no-input
$(VENV)/.installed: pyproject.toml
	@echo "installing vtp into $(VENV) (a minute or two the first time) ..."
	@$(PY) -m venv $(VENV)
	@$(PIP) install -qq --upgrade pip
	@$(PIP) install -qq -e .
	@touch $@

install: $(VENV)/.installed ## create .venv and install vtp (what `make demo` and every command need)
	@$(VENV)/bin/python -c 'import sys, vtp; v = sys.version_info; print(f"vtp {vtp.__version__} installed in $(VENV) (python {v.major}.{v.minor}): $(VTP)")'

# the test suite's tools and extras, kept out of `make install` (and so `make demo`): pytest, ruff, import-linter,
# Playwright, the docs tools, Ray and the PostgreSQL driver. The browser of the site's test and the PostgreSQL
# server are Debian's packages, chromium and postgresql (.ci/run installs both; tests/conftest.py starts the server)
$(VENV)/.test-deps: $(VENV)/.installed
	@echo "installing the test, docs, ray, postgres, lerobot and mujoco extras, and robomimic, into $(VENV) ..."
	@$(PIP) install -qq -e '.[test,docs,ray,postgres,lerobot,mujoco]'
	@# robomimic's dataset reader alone: its own requirements take a torchvision that does not run beside the CPU torch
	@$(PIP) install -qq --no-deps robomimic==0.3.0 termcolor
	@touch $@

test-deps: $(VENV)/.test-deps ## install what the tests, lint and docs need beyond `make install`

# The site's browser test runs in a pytest process of its own: Chromium and the test's local HTTP server apart from
# the threads, signal handlers and children that the suite's hundreds of fits leave in the test process
test: install test-deps lint docs ## lint, the docs build, then the test suite (fast tests; CI runs this)
	$(VENV)/bin/python -m pytest --durations=15 -m "not slow and not browser"
	$(VENV)/bin/python -m pytest -m browser tests/docs/test_site_browser.py

# First the pages' lists that Python-Markdown would render otherwise than written (docs/check_markdown.py). mkdocs
# and mkdocs-material print notices about their future on every build; the variables silence them. The INFO
# lines are filtered, not --quiet'ed: --quiet drops the warnings that --strict counts, and the build passes
docs: install test-deps ## build the documentation site into site/ (mkdocs build --strict: a broken link or API name fails)
	@$(VENV)/bin/python docs/check_markdown.py
	@set -o pipefail; NO_MKDOCS_2_WARNING=1 DISABLE_MKDOCS_2_WARNING=true $(VENV)/bin/mkdocs build --strict 2>&1 \
	  | { grep -v -e '^INFO ' -e '^  - ' || true; }
	@echo "docs: built site/ with mkdocs build --strict (open site/index.html: it works from disk, offline)"

lint: install test-deps ## ruff over the code, tests, benchmarks and results scripts; the layers' import contract
	$(VENV)/bin/ruff check vtp tests benchmarks docs
	PYTHONPATH=. $(VENV)/bin/lint-imports

test-slow: install test-deps ## the slow tests too
	$(VENV)/bin/python -m pytest -m "slow or not slow"

data: install ## the paper-scale dataset (~50k samples, 40k for training) into data/default
	$(VTP) data --config configs/data/default.yaml --out data/default

data-small: install ## the small dataset (4000 samples) into data/small
	$(VTP) data --config configs/data/small.yaml --out data/small

data-control: install ## data for the closed loop: data/default's scene with held presses, into data/control
	$(VTP) data --config configs/data/control.yaml --out data/control

data-control-x4: install ## 4x data/control's training data (160k samples), its test split's size, into data/control_x4 (resumable)
	$(VTP) data --config configs/data/control_x4.yaml --out data/control_x4

data-x2: install ## twice data/default: its scene, 1000 episodes (80k training samples), into data/x2 (~19 min)
	$(VTP) data --config configs/data/default.yaml --episodes 1000 --out data/x2

data-finger12: install ## a second robot: data/default's scene with a 12-link finger and a 96x96 camera, into data/finger12
	$(VTP) data --config configs/data/finger12.yaml --out data/finger12

data-x4: install ## 4x data/default's training data (160k samples), its test split's size, into data/x4 (resumable)
	$(VTP) data --config configs/data/x4.yaml --out data/x4

data-x8: install ## 8x data/default's training data (320k samples), its test split's size, into data/x8 (resumable)
	$(VTP) data --config configs/data/x8.yaml --out data/x8

floor: install ## the next-force RMSE the scene leaves to chance, by branching the simulator: $(DATA)/floor
	$(VTP) data floor --data $(DATA)

data-oracle: install ## data/default's samples with the simulator's oracle state (vtp data --oracle_state), into data/default_oracle
	$(VTP) data --config configs/data/default.yaml --oracle_state --out data/default_oracle

budget: install ## the next force's error budget of $(DATA) (a --oracle_state folder): $(DATA)/budget; BUDGET_ARGS="--reference N --floor F"
	$(VTP) budget --data $(DATA) $(BUDGET_ARGS)

baselines: install ## fit and score the baselines of $(DATA) (persistence, Ridge, MLP, privileged, contact classifiers)
	$(VTP) baselines --data $(DATA)

preview: install ## a PNG strip of one episode of $(DATA): frames, flow, force
	$(VTP) data preview --data $(DATA)

fit-proprio: install ## train the proprioception-only model on $(DATA)
	$(VTP) fit --config configs/proprio.yaml --data.init_args.root $(DATA) --model.init_args.network.latent_dim $(LATENT) --trainer.max_epochs $(EPOCHS) --test_after_fit true

fit-vision-prop: install ## train the vision+proprioception model on $(DATA)
	$(VTP) fit --config configs/vision_prop.yaml --data.init_args.root $(DATA) --model.init_args.network.latent_dim $(LATENT) --trainer.max_epochs $(EPOCHS) --test_after_fit true

fit-vision-prop-flow: install ## train the vision in, flow out model on $(DATA)
	$(VTP) fit --config configs/vision_prop_flow.yaml --data.init_args.root $(DATA) --model.init_args.network.latent_dim $(LATENT) --trainer.max_epochs $(EPOCHS) --test_after_fit true

# `make demo` (docs/results/demo.md): data/small, its baselines, configs/vision_prop.yaml with the budget of
# configs/demo.yaml tested beside them, then both analyses on part of the test split. One thread per process and
# two processes at a time (the baselines beside the fit, the two analyses side by side): on 2 cores, a process's
# two threads that wait on each other are several times slower as soon as anything else runs.
DEMO := runs/demo
DEMO_DATA := data/small
DEMO_CKPT := $(DEMO)/checkpoints/best.ckpt
demo: install ## the claim in under 5 min on 2 cores, install included: data/small, baselines, vision_prop tested beside them, analyses
	$(VTP) data --config configs/data/small.yaml --out $(DEMO_DATA)
	@rm -rf $(DEMO)/checkpoints; mkdir -p $(DEMO)
	@echo "vtp baselines --data $(DEMO_DATA), beside the fit (its output: $(DEMO)/baselines.log)"
	export OMP_NUM_THREADS=1; \
	$(VTP) baselines --data $(DEMO_DATA) > $(DEMO)/baselines.log 2>&1 & baselines=$$!; \
	$(VTP) fit --config configs/vision_prop.yaml --config configs/demo.yaml --data.init_args.root $(DEMO_DATA) \
	    --trainer.logger.init_args.save_dir $(DEMO) --checkpoint.dirpath $(DEMO)/checkpoints --checkpoint.filename best \
	    --test_after_fit true; fit=$$?; \
	wait $$baselines || { cat $(DEMO)/baselines.log; exit 1; }; exit $$fit
	export OMP_NUM_THREADS=1; \
	$(VTP) analyze generative --ckpt_path $(DEMO_CKPT) --out $(DEMO)/analysis/generative --max_samples 200 \
	    --max_windows 32 --repeats 1 --no_progress > $(DEMO)/generative.log 2>&1 & generative=$$!; \
	$(VTP) analyze latent --ckpt_path $(DEMO_CKPT) --out $(DEMO)/analysis/latent --max_samples 400 --perplexities 30 \
	    --tsne_max_points 400 --no_progress; latent=$$?; \
	wait $$generative; generative=$$?; cat $(DEMO)/generative.log; test $$latent = 0 -a $$generative = 0
	@echo "done: see $(DEMO)/analysis/latent/table1.md, $(DEMO)/analysis/generative/report.md; tensorboard --logdir $(DEMO)"

analyze: install ## interpret a checkpoint: make analyze CKPT=runs/.../best.ckpt
	$(VTP) analyze latent --ckpt_path $(CKPT)
	$(VTP) analyze generative --ckpt_path $(CKPT)

# SWEEP_WORKERS `vtp sweep` processes side by side on one study (its SQLite file), one thread per trial; the
# target fails if any of them does
SWEEP_WORKERS ?= 2
define sweep_workers
pids=""; for i in $$(seq $(SWEEP_WORKERS)); do $(VTP) sweep --config $(1) & pids="$$pids $$!"; done; for p in $$pids; do wait $$p || exit 1; done
endef

sweep-grid: install ## the paper's grid: latent 16/64/128 x 3 modality cases x seeds (long)
	$(VTP) sweep --config sweeps/paper_grid.yaml

sweep-grid-small: install ## the paper's grid on data/small (2 workers on 2 cores), then its report
	$(call sweep_workers,sweeps/paper_grid_small.yaml)
	$(VTP) report --study sweeps_out/paper_grid_small/paper_grid_small.db --out docs/results/paper_grid_small

paper-scale: install ## the README's data/default table: 3 cases x 3 seeds (~75 min, 2 workers on 2 cores), its report, the per-case table
	$(call sweep_workers,sweeps/paper_scale.yaml)
	$(VTP) report --study sweeps_out/paper_scale/paper_scale.db --out docs/results/paper_scale
	$(VTP) compare --seeds sweeps_out/paper_scale/trial_* --out docs/results/paper_scale

sweep-tune: install ## TPE over lr, beta, widths with median pruning
	$(VTP) sweep --config sweeps/tune.yaml

STUDY ?= paper_grid_small
report: install ## Fig. 8A and Table 1 from a study: make report STUDY=paper_grid_small
	$(VTP) report --study $(STUDY) --out reports/$(STUDY)

CONTROL_RUN := runs/control_model
control: install | data/control/dataset.json ## vision_prop fitted on data/control, then `vtp control` touch and avoid with it (~1 h)
	$(VTP) fit --config configs/vision_prop.yaml --data.init_args.root data/control --test_after_fit true \
	  --trainer.logger.init_args.save_dir runs --trainer.logger.init_args.name control_model \
	  --checkpoint.dirpath $(CONTROL_RUN)/checkpoints
	$(VTP) control --ckpt_path $$(ls -t $(CONTROL_RUN)/checkpoints/best-*.ckpt | head -1) --task touch avoid \
	  --controllers learned,random,reactive --out docs/results/control

# the closed loops' data, written first where it is missing or unfinished (`vtp data` writes dataset.json last)
data/control/dataset.json: ; $(MAKE) data-control
data/control_x4/dataset.json: ; $(MAKE) data-control-x4

# the closed loop with the model of the most data: vision_prop on data/control_x4 for the learning curve's 10 epochs
# at 160k (resumable from its last.ckpt), then the same table as `make control`
CONTROL_X4_RUN := runs/control_x4_model/version_0
control-x4: install | data/control_x4/dataset.json ## vision_prop fitted on data/control_x4 (160k), then `vtp control` touch and avoid with it (long)
	last=$(CONTROL_X4_RUN)/checkpoints/last.ckpt; \
	test -f $(CONTROL_X4_RUN)/test_metrics.json || $(VTP) fit --config configs/vision_prop.yaml \
	  --data.init_args.root data/control_x4 --trainer.max_epochs 10 --test_after_fit true \
	  --trainer.logger.init_args.save_dir runs --trainer.logger.init_args.name control_x4_model \
	  $$(test -f $$last && echo "--ckpt_path $$last") || exit 1
	$(VTP) control --ckpt_path $$(ls -t $(CONTROL_X4_RUN)/checkpoints/best-*.ckpt | head -1) --task touch avoid \
	  --controllers learned,random,reactive --out docs/results/control/x4

# PlaNet's loop on the `make control` model: each round records touch and avoid on the next seed with the
# latest model, merges every recording so far into data/control's training split, and fits again
LOOP_SEEDS ?= 2 5 6
LOOP := runs/control_loop
control-loop: install ## PlaNet's loop: record with the latest model on each of LOOP_SEEDS (2 5 6), merge, fit again; then control (~1.5 h)
	@ckpt=$$(ls -t $(CONTROL_RUN)/checkpoints/best-*.ckpt | head -1); recordings=""; \
	test -n "$$ckpt" || { echo "no model in $(CONTROL_RUN): run make control first"; exit 1; }; \
	for seed in $(LOOP_SEEDS); do \
	  $(VTP) control --ckpt_path $$ckpt --task touch avoid --seed $$seed --controllers learned,reactive --quiet \
	    --record $(LOOP)/s$$seed/record --out $(LOOP)/s$$seed/reports || exit 1; \
	  recordings="$$recordings $(LOOP)/s$$seed/record"; \
	  $(VTP) data merge data/control $$recordings --out $(LOOP)/s$$seed/data || exit 1; \
	  $(VTP) fit --config configs/vision_prop.yaml --data.init_args.root $(LOOP)/s$$seed/data --test_after_fit true \
	    --trainer.logger.init_args.save_dir $(LOOP)/s$$seed --trainer.logger.init_args.name model \
	    --checkpoint.dirpath $(LOOP)/s$$seed/checkpoints || exit 1; \
	  ckpt=$$(ls -t $(LOOP)/s$$seed/checkpoints/best-*.ckpt | head -1); \
	done; \
	$(VTP) control --ckpt_path $$ckpt --task touch avoid --controllers learned,random,reactive --out $(LOOP)/control

# test RMSE against training samples: vtp fits and the baselines on the first N training shards (1000 samples
# each) of CURVE_DATA, one target per run: `make -j2 data-curve` runs two at a time (one torch thread each), and a
# run stopped midway resumes from its last.ckpt the next time (a finished one, with its test_metrics.json, is
# kept). Budget: the recipe's 20 epochs at 40 shards, and ceil(20 sqrt(40 / N)) at N shards: the optimiser's steps
# grow as the square root of the data (10 epochs at 160, 8 at 320), as the same steps at 4x the data leave the
# model short of fitting it (docs/results/data_curve). CURVE_SEEDS at CURVE_SEEDED (seed 0 elsewhere);
# vision_prop_flow at CURVE_FLOW_AT.
CURVE_DATA ?= data/x8
CURVE_SHARDS ?= 10 20 40 80 160 320
CURVE_CASES ?= proprio vision_prop
CURVE_SEEDS ?= 0 1 2
CURVE_SEEDED ?= 40 160
CURVE_FLOW_AT ?= 40 160
CURVE_RUNS = runs/data_curve/$(notdir $(CURVE_DATA))
curve_seeds = $(if $(filter $(1),$(CURVE_SEEDED)),$(CURVE_SEEDS),0)
CURVE_FITS = $(foreach n,$(CURVE_SHARDS),$(foreach c,$(CURVE_CASES),$(foreach s,$(call curve_seeds,$(n)),$(CURVE_RUNS)/$(c)-$(n)-s$(s)/version_0/test_metrics.json))) \
             $(foreach n,$(filter $(CURVE_FLOW_AT),$(CURVE_SHARDS)),$(CURVE_RUNS)/vision_prop_flow-$(n)-s0/version_0/test_metrics.json)
# the baselines on the same samples, and at CURVE_SEEDED with the mirror images too (the augmentation the fits have)
CURVE_BASELINES = $(foreach n,$(CURVE_SHARDS),$(CURVE_RUNS)/baselines-$(n)/baselines.json) \
                  $(foreach n,$(filter $(CURVE_SEEDED),$(CURVE_SHARDS)),$(CURVE_RUNS)/baselines_mirror-$(n)/baselines.json)

# the sizes this curve does not fit itself, from another folder of the scene (CURVE_CROSS_FROM, data/x4's curve for
# data/x8): its fits at CURVE_CROSS, every seed, `vtp test`ed on CURVE_DATA's test split (seconds each), beside
# CURVE_DATA's own baselines at those sizes. They put that folder's curve on this test split, and against their
# own test figures they show how far two test splits of one size differ.
CURVE_CROSS_FROM ?= $(if $(filter data/x8,$(CURVE_DATA)),runs/data_curve/x4)
CURVE_CROSS ?= $(if $(CURVE_CROSS_FROM),$(filter-out $(CURVE_SHARDS),10 20 40 80 160))
CROSS_TAG = from_$(notdir $(CURVE_CROSS_FROM))
CURVE_CROSS_TESTS = $(foreach n,$(CURVE_CROSS),$(foreach c,$(CURVE_CASES),$(foreach s,$(call curve_seeds,$(n)),$(CURVE_RUNS)/$(c)-$(n)-s$(s)-$(CROSS_TAG)/version_0/test_metrics.json))) \
                    $(foreach n,$(filter $(CURVE_FLOW_AT),$(CURVE_CROSS)),$(CURVE_RUNS)/vision_prop_flow-$(n)-s0-$(CROSS_TAG)/version_0/test_metrics.json)
CURVE_BASELINES += $(foreach n,$(CURVE_CROSS),$(CURVE_RUNS)/baselines-$(n)/baselines.json)

# the curve's data is written first where it is missing or unfinished: `vtp data` writes dataset.json last
$(CURVE_FITS) $(CURVE_BASELINES) $(CURVE_CROSS_TESTS): | $(CURVE_DATA)/dataset.json
data/default/dataset.json: ; $(MAKE) data
data/x4/dataset.json: ; $(MAKE) data-x4
data/x8/dataset.json: ; $(MAKE) data-x8

$(CURVE_RUNS)/%/version_0/test_metrics.json: | install
	@name=$*; case=$${name%%-*}; rest=$${name#*-}; shards=$${rest%%-*}; seed=$${rest#*-s}; \
	last=$(CURVE_RUNS)/$$name/version_0/checkpoints/last.ckpt; resume=$$(test -f $$last && echo "--ckpt_path $$last"); \
	set -x; OMP_NUM_THREADS=1 $(VTP) fit --config configs/$$case.yaml --data.init_args.root $(CURVE_DATA) \
	  --data.init_args.train_shards $$shards --trainer.max_epochs $$(awk -v n=$$shards 'BEGIN { e = 20 * sqrt(40 / n); print (e == int(e)) ? e : int(e) + 1 }') \
	  --seed_everything $$seed --test_after_fit true --trainer.enable_progress_bar false \
	  --trainer.logger.init_args.save_dir $(CURVE_RUNS) --trainer.logger.init_args.name $$name $$resume

$(CURVE_RUNS)/%-$(CROSS_TAG)/version_0/test_metrics.json: | install
	@name=$*; case=$${name%%-*}; ckpt=$$(ls $(CURVE_CROSS_FROM)/$$name/version_0/checkpoints/best-*.ckpt 2>/dev/null | head -1); \
	test -n "$$ckpt" || { echo "no best-*.ckpt in $(CURVE_CROSS_FROM)/$$name/version_0/checkpoints: fit that curve first"; exit 1; }; \
	set -x; OMP_NUM_THREADS=1 $(VTP) test --config configs/$$case.yaml --ckpt_path $$ckpt --data.init_args.root $(CURVE_DATA) \
	  --trainer.enable_progress_bar false --trainer.logger.init_args.save_dir $(CURVE_RUNS) \
	  --trainer.logger.init_args.name $$name-$(CROSS_TAG)

$(CURVE_RUNS)/baselines-%/baselines.json: | install
	OMP_NUM_THREADS=1 $(VTP) baselines --data $(CURVE_DATA) --train_shards $* --out $(CURVE_RUNS)/baselines-$*

$(CURVE_RUNS)/baselines_mirror-%/baselines.json: | install
	OMP_NUM_THREADS=1 $(VTP) baselines --data $(CURVE_DATA) --train_shards $* --mirror --out $(CURVE_RUNS)/baselines_mirror-$*

data-curve: $(CURVE_FITS) $(CURVE_CROSS_TESTS) $(CURVE_BASELINES) ## the learning curve: fits and baselines on the first CURVE_SHARDS training shards of CURVE_DATA (data/x8; long, resumable: make -j2)
	$(VTP) data-curve $(CURVE_RUNS) --out docs/results/data_curve/$(notdir $(CURVE_DATA))

bench: install ## the benchmarks, each printing its ratio against its reference
	$(VENV)/bin/python benchmarks/bench_sim.py
	$(VENV)/bin/python benchmarks/bench_loader.py --data $(DATA)
	$(VENV)/bin/python benchmarks/bench_latency.py
	$(VENV)/bin/python benchmarks/bench_train.py --data $(DATA)
	$(VENV)/bin/python benchmarks/bench_control.py

tensorboard: install ## TensorBoard over every run
	$(VENV)/bin/tensorboard --logdir runs

clean: ## remove runs and reports (keeps data and .venv)
	rm -rf runs reports lightning_logs

# A robot from another physics engine (docs/results/mujoco_finger): the MuJoCo finger of its finger.xml, recorded
# by its record.py through DatasetWriter into MUJOCO_DATA (150 episodes of 50 steps), the baselines there (the fits'
# test tables print beside them), then the three shipped configs fitted and tested on it for MUJOCO_EPOCHS, one
# process at a time with one torch thread. Each step is kept once written (the data's dataset.json, baselines.json
# and a run's test_metrics.json come last) and a fit stopped midway resumes from its last.ckpt; last, the
# baselines and `vtp compare`'s table of the three runs are copied beside the page.
MUJOCO_DATA ?= data/mujoco_finger
MUJOCO_RUNS ?= runs/mujoco_finger
MUJOCO_EPOCHS ?= 20
MUJOCO_PAGE := docs/results/mujoco_finger
MUJOCO_FITS := $(foreach c,proprio vision_prop vision_prop_flow,$(MUJOCO_RUNS)/$(c)/version_0/test_metrics.json)
.PHONY: mujoco-finger

$(VENV)/.mujoco: $(VENV)/.installed
	@echo "installing the mujoco extra into $(VENV) ..."
	@$(PIP) install -qq -e '.[mujoco]'
	@touch $@

$(MUJOCO_DATA)/dataset.json: | $(VENV)/.mujoco
	OMP_NUM_THREADS=1 $(VENV)/bin/python $(MUJOCO_PAGE)/record.py --out $(MUJOCO_DATA)

$(MUJOCO_DATA)/baselines.json: | $(MUJOCO_DATA)/dataset.json
	OMP_NUM_THREADS=1 $(VTP) baselines --data $(MUJOCO_DATA)

$(MUJOCO_RUNS)/%/version_0/test_metrics.json: | $(MUJOCO_DATA)/baselines.json
	@last=$(MUJOCO_RUNS)/$*/version_0/checkpoints/last.ckpt; resume=$$(test -f $$last && echo "--ckpt_path $$last"); \
	set -x; OMP_NUM_THREADS=1 $(VTP) fit --config configs/$*.yaml --data.init_args.root $(MUJOCO_DATA) \
	  --trainer.max_epochs $(MUJOCO_EPOCHS) --test_after_fit true --trainer.enable_progress_bar false \
	  --trainer.logger.init_args.save_dir $(MUJOCO_RUNS) --trainer.logger.init_args.name $* $$resume

mujoco-finger: $(MUJOCO_FITS) ## a robot from MuJoCo: 150 episodes into data/mujoco_finger, its baselines, the three cases fitted and tested (~10 min)
	cp $(MUJOCO_DATA)/baselines.md $(MUJOCO_DATA)/baselines.json $(MUJOCO_PAGE)/
	$(VTP) compare $(MUJOCO_RUNS)/*/version_0 --out $(MUJOCO_PAGE)
