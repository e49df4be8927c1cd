# Vision, proprioception and touch in; proprioception and force out: vision_prop given the force sensors at t.
# vtp fit --config configs/vision_prop_touch.yaml [--data.init_args.root DIR]. Why touch: the error budget finds
# the contacts at t the piece of the state that helps a learner most (docs/results/error_budget).
seed_everything: 0
model:
  class_path: vtp.model.PerceptionModule
  init_args:
    network:
      # force: each contact sensor's reading at t (configs/vision_prop.yaml goes without it); velocity:
      # proprio_t - proprio_t-1, which no single reading shows (docs/guides/recipe.md)
      inputs: [vision, proprio, velocity, force]
      outputs: [proprio, force]
      latent_dim: 64
      hidden_dim: 512          # one hidden layer of 512 per MLP (docs/guides/recipe.md)
      depth: 1
      # a third of the FLOPs of (32, 64, 128, 256), several times the training throughput, and the same test RMSE
      # (measured: docs/results/recipe)
      cnn_channels: [16, 32, 64, 128]
      heads:
        # training targets beside the outputs (docs/guides/recipe.md): each link's contact at t+1 (a classifier the
        # contact metrics score), and each link's distance to the nearest box at t from the encoded latent, which
        # makes the image encoder find the boxes; plus random image shifts of up to 4 px. auto: on where the data hold
        # the target and off elsewhere, which the fit says in one line at its start; a number is that weight, and
        # refused for data without its target. The paper's model: --model.init_args.network.heads.contact_weight 0
        # --model.init_args.network.heads.distance_weight 0 --model.init_args.image_shift 0
        contact_weight: auto     # 1.0 where the data hold force
        # auto: 30 where the data hold object_distance.npy (vtp's simulator records it), not proprio's 10: the camera
        # is what the heavier head asks more of (measured: docs/results/recipe)
        distance_weight: auto
    beta: 0.001
    kl_warmup_steps: 500
    lr: 0.001
    lr_schedule: cosine      # to lr * lr_min_ratio at trainer.max_epochs
    lr_min_ratio: 0.01
    image_shift: 4
    # each training sample replaced by its mirror image across the scene's plane of symmetry half the time
    # (vtp/data/mirror.py; docs/guides/recipe.md): every box layout and motion seen both ways. auto: 0.5 where the
    # data's layout declares a mirror image and its scene keeps it, off elsewhere. Off: --model.init_args.mirror 0
    mirror: auto
data:
  class_path: vtp.data.ShardDataModule
  init_args:
    root: data/small
    batch_size: 64
    num_workers: 2
    in_memory: true          # read each split once, batches sliced in memory (~0.5 GB per image key on data/default)
trainer:
  max_epochs: 20
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: runs
      name: vision_prop_touch
      default_hp_metric: false
  callbacks:
    - class_path: lightning.pytorch.callbacks.EarlyStopping
      init_args: {monitor: val/loss, mode: min, patience: 5}
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args: {logging_interval: epoch}
    # Table 1 MI scalars, Fig. 4 figures and the projector, on the first 1000 val samples, every 5 epochs
    # (its cost: docs/results/benchmarks). The full t-SNE perplexity sweep: `vtp analyze latent`.
    - class_path: vtp.training.callbacks.LatentSpaceMonitor
      init_args:
        every_n_epochs: 5
        max_samples: 1000
        force_summary: total
        perplexities: [30]
        tsne_rule: penalized
        tsne_max_points: 500
        log_embedding: true
