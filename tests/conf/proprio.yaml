# A tiny proprio model for tests: a few seconds per fit on 2 CPU cores.
seed_everything: 0
model:
  class_path: vtp.model.PerceptionModule
  init_args:
    network:
      inputs: [proprio]
      outputs: [proprio, force]
      latent_dim: 8
      code_dim: 16
      hidden_dim: 32
      depth: 1
      cnn_channels: [8, 16, 32, 32]
    kl_warmup_steps: 10
data:
  class_path: vtp.data.ShardDataModule
  init_args:
    root: REPLACE_WITH_TINY_DATA
    batch_size: 8
    num_workers: 0
    shuffle_buffer: 16
trainer:
  max_epochs: 2
  accelerator: cpu
  devices: 1
  enable_progress_bar: false
  enable_model_summary: false
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: runs
      name: proprio
      default_hp_metric: false
