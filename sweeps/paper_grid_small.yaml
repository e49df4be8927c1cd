# paper_grid on data/small (4000 samples: `vtp data --config configs/data/small.yaml --out data/small`), sized
# to finish within the hour on a 2-core CPU: 3 latent sizes x 3 modality cases x 3 seeds = 27 trials of 8 epochs.
# Two workers side by side (`make sweep-grid-small`, or the `vtp sweep` line in two shells) share the study; its
# results and timings: docs/results/paper_grid_small.
#   vtp sweep --config sweeps/paper_grid_small.yaml
#   vtp report --study sweeps_out/paper_grid_small/paper_grid_small.db
# Config paths are relative to this file's folder; `fixed` values go to LightningCLI unchanged.
study:
  name: paper_grid_small
  storage: null                 # sqlite:///<out>/paper_grid_small.db
  directions: [minimize, minimize]
  objectives: [test/rmse_proprio, test/rmse_force]
  sampler:
    class_path: optuna.samplers.GridSampler
    init_args: {seed: 0}
  pruner: null
  heartbeat: {interval: 30, grace_period: 120, max_retry: 2}
out: sweeps_out/paper_grid_small
n_trials: null
modalities:
  proprio: ../configs/proprio.yaml
  vision_prop: ../configs/vision_prop.yaml
  vision_prop_flow: ../configs/vision_prop_flow.yaml
fixed:
  trainer.max_epochs: 8
  trainer.enable_progress_bar: false
  model.init_args.kl_warmup_steps: 150    # 3 of the 8 epochs (50 steps each); the configs' 500 outlast the run
  data.init_args.root: data/small
space:
  modality: {type: categorical, choices: [proprio, vision_prop, vision_prop_flow]}
  model.init_args.network.latent_dim: {type: categorical, choices: [16, 64, 128]}
  seed_everything: {type: categorical, choices: [0, 1, 2]}
mi: {split: test, max_samples: 1000, force_summary: total, force: force, seed: 0}   # the test split: 400 samples
torch_threads: 1                # 1 thread: on a busy 2-core CPU far faster than torch's default (docs/results/benchmarks)
