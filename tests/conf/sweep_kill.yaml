# Test sweep: one grid point, fast heartbeats, so that a trial a killed worker left RUNNING goes stale in 2 s.
study:
  name: kill
  sampler: {class_path: optuna.samplers.GridSampler}
  heartbeat: {interval: 1, grace_period: 2, max_retry: 1}
config: proprio.yaml
space:
  model.init_args.network.latent_dim: [4]
mi: null
torch_threads: 1   # the tiny models run fastest on one thread of a busy CPU
