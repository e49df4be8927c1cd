# Test sweep: 2 grid points of the tiny proprio model (config paths are relative to this file's folder).
study:
  name: grid
  direction: minimize
  objective: test/rmse_force
  sampler: {class_path: optuna.samplers.GridSampler}
modalities:
  proprio: proprio.yaml
fixed:
  trainer.max_epochs: 1   # one epoch is a trial: what the tests check needs no more
space:
  modality: [proprio]
  model.init_args.network.latent_dim: [4, 8]
mi: {max_samples: 100}
torch_threads: 1   # the tiny models run fastest on one thread of a busy CPU
