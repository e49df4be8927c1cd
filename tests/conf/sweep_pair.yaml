# Test sweep: a 4-point grid (2 modality cases x 2 latent sizes) of tiny models, two objectives.
# Config paths are relative to this file's folder; the tests pass the data root with --set.
study:
  name: pair
  directions: [minimize, minimize]
  objectives: [test/rmse_proprio, test/rmse_force]
  sampler: {class_path: optuna.samplers.GridSampler, init_args: {seed: 0}}
  heartbeat: {interval: 1, grace_period: 3, max_retry: 1}
modalities:
  proprio: proprio.yaml
  vision_prop: vision_prop.yaml
fixed:
  trainer.max_epochs: 1
space:
  modality: {type: categorical, choices: [proprio, vision_prop]}
  model.init_args.network.latent_dim: {type: categorical, choices: [4, 8]}
mi: {max_samples: 100}
torch_threads: 1   # the tiny models run fastest on one thread of a busy CPU
