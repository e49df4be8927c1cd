# Hyper-parameter search for the vision-as-input model: TPE over learning rate, beta and widths, with median
# pruning on val/loss (PyTorchLightningPruningCallback, one report per validation epoch).
#   vtp sweep --config sweeps/tune.yaml [--n_trials 40]     (n_trials is the study's total, all workers together)
# The objective is the best val/loss of each trial (its checkpoint's score): the test split stays out of the
# choice. val/loss holds beta * KL, so it favours small beta; to rank by force prediction instead, set
# `objective: val/rmse_force` (at the best epoch) and `pruning.monitor: val/rmse_force`.
# Config paths are relative to this file's folder; `fixed` values go to LightningCLI unchanged.
study:
  name: tune
  storage: null                 # sqlite:///<out>/tune.db
  direction: minimize
  objective: val/loss_best
  sampler:
    class_path: optuna.samplers.TPESampler
    init_args: {seed: 0, n_startup_trials: 8, multivariate: true}
  pruner:
    class_path: optuna.pruners.MedianPruner
    init_args: {n_startup_trials: 5, n_warmup_steps: 3}   # steps are epochs
  heartbeat: {interval: 60, grace_period: 300, max_retry: 1}
out: sweeps_out/tune
n_trials: 40
config: ../configs/vision_prop.yaml
fixed:
  trainer.max_epochs: 20
  data.init_args.root: data/small
space:
  model.init_args.lr: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}
  model.init_args.beta: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
  model.init_args.network.hidden_dim: {type: categorical, choices: [128, 256, 512]}
  model.init_args.network.code_dim: {type: categorical, choices: [32, 64, 128]}
  model.init_args.network.depth: {type: int, low: 1, high: 3}
  model.init_args.network.latent_dim: {type: categorical, choices: [16, 64, 128]}
pruning:
  monitor: val/loss
mi: {split: test, max_samples: 1000, force_summary: total, force: force, seed: 0}
torch_threads: null             # torch.set_num_threads for the trials; 1 is much faster on a busy 2-core CPU
