# The paper-scale table (docs/results/paper_scale, with its timings): the three modality cases at latent 64,
# three seeds, the recipe of configs/ as it is (velocity input, one hidden layer of 512, cosine schedule over
# 20 epochs, early stopping, the heads, mirror images, in-memory data) on data/default (40k training samples).
# Two workers share the study: `make paper-scale` starts SWEEP_WORKERS (2) of them, or run the `vtp sweep` line in two shells (the study is
# shared through its SQLite file).
#   make data && vtp baselines --data data/default
#   vtp sweep --config sweeps/paper_scale.yaml
#   vtp report --study paper_scale --out docs/results/paper_scale
#   vtp compare --seeds sweeps_out/paper_scale/trial_* --out docs/results/paper_scale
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
  trainer.enable_progress_bar: false
  data.init_args.root: data/default
space:
  modality: {type: categorical, choices: [proprio, vision_prop, vision_prop_flow]}
  model.init_args.network.latent_dim: {type: categorical, choices: [64]}
  seed_everything: {type: categorical, choices: [0, 1, 2]}
mi: {split: test, max_samples: 1000, force_summary: total, force: force, seed: 0}
torch_threads: 1                # one per worker: two workers on the 2-core CPU
