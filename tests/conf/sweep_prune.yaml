# Test sweep: a pruner that prunes every trial at its first validation epoch (val/loss > -1e9 always).
study:
  name: prune
  objective: val/loss_best
  sampler: {class_path: optuna.samplers.RandomSampler, init_args: {seed: 0}}
  pruner: {class_path: optuna.pruners.ThresholdPruner, init_args: {upper: -1.0e+9}}
n_trials: 1
config: proprio.yaml
space:
  model.init_args.lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
pruning: {monitor: val/loss}
torch_threads: 1   # the tiny models run fastest on one thread of a busy CPU
