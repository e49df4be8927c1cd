# Test sweep: lr = 1e12 diverges at the first step (FloatingPointError: non-finite loss), lr = 1e-3 trains.
study:
  name: crash
  sampler: {class_path: optuna.samplers.GridSampler}
config: proprio.yaml
fixed:
  trainer.max_epochs: 1   # one epoch is a trial: what the tests check needs no more
space:
  model.init_args.lr: [1.0e+12, 1.0e-3]
mi: null
torch_threads: 1   # the tiny models run fastest on one thread of a busy CPU
