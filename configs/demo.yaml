# The budget of `make demo` (docs/results/demo.md), read after the recipe's config:
#   vtp fit --config configs/vision_prop.yaml --config configs/demo.yaml
# The same model, heads and augmentations, with a budget for 2 CPU cores: an image encoder of half the channels,
# 25 epochs, and no latent-space figures during training (the demo runs `vtp analyze latent` afterwards).
model:
  init_args:
    network:
      cnn_channels: [8, 16, 32, 64]
trainer:
  max_epochs: 25
  callbacks:
    - class_path: lightning.pytorch.callbacks.EarlyStopping
      init_args: {monitor: val/loss, mode: min, patience: 5}
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: epoch}
