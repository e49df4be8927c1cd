# Proprioception in; proprioception and force out (the paper's "only proprioception").
# vtp fit --config configs/proprio.yaml [--model.init_args.latent_dim 16|64|128] [--data.init_args.root DIR]
seed_everything: 0
model:
  class_path: vtp.model.PerceptionModule
  init_args:
    inputs: [proprio]
    outputs: [proprio, force]
    latent_dim: 64
    beta: 0.001
    kl_warmup_steps: 500
    lr: 0.001
data:
  class_path: vtp.data.ShardDataModule
  init_args:
    root: data/small
    batch_size: 64
    num_workers: 2
trainer:
  max_epochs: 20
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: runs
      name: proprio
      default_hp_metric: false
