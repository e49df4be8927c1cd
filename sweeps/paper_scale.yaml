# The README's paper-scale table: the three modality cases at latent 64, one seed, the recipe of configs/
# (cosine schedule, in-memory data, early stopping) for 10 epochs on data/default (40k training samples).
#   make data && vtp baselines --data data/default
#   vtp sweep --config sweeps/paper_scale.yaml
#   vtp report --study paper_scale --out docs/results/paper_scale
study:
  name: paper_scale
  directions: [minimize, minimize]
  objectives: [test/rmse_proprio, test/rmse_force]
  sampler:
    class_path: optuna.samplers.GridSampler
    init_args: {seed: 0}
out: sweeps_out/paper_scale
modalities:
  proprio: ../configs/proprio.yaml
  vision_prop: ../configs/vision_prop.yaml
  vision_prop_flow: ../configs/vision_prop_flow.yaml
fixed:
  trainer.max_epochs: 10
  trainer.enable_progress_bar: false
  data.init_args.root: data/default
space:
  modality: {type: categorical, choices: [proprio, vision_prop, vision_prop_flow]}
  model.init_args.latent_dim: {type: categorical, choices: [64]}
  seed_everything: {type: categorical, choices: [0]}
mi: {split: test, max_samples: 1000, force_summary: total, force: force, seed: 0}
torch_threads: 2
