# The paper's Fig. 8A and Table 1: latent size 16/64/128 x the three modality cases x 3 seeds (27 trials),
# every point once (GridSampler), no pruning. Data: the paper-scale set (about 40k training samples):
#   vtp data --config configs/data/default.yaml --out data/default
#   vtp sweep --config sweeps/paper_grid.yaml        (run it again to continue; more processes share the study)
#   vtp report --study sweeps_out/paper_grid/paper_grid.db
# Config paths are relative to this file's folder; values under `fixed` go to LightningCLI unchanged
# (a relative data root is relative to the working directory, as for `vtp fit`).
study:
  name: paper_grid
  storage: null                 # sqlite:///<out>/paper_grid.db; or postgresql://..., journal:PATH, PATH.log
  directions: [minimize, minimize]
  objectives: [test/rmse_proprio, test/rmse_force]   # the two panels of Fig. 8A (best checkpoint, test split)
  sampler:
    class_path: optuna.samplers.GridSampler
    init_args: {seed: 0}        # search_space is filled in from `space`
  pruner: null
  heartbeat: {interval: 60, grace_period: 300, max_retry: 2}   # a killed worker's trial is retried after 5 min
out: sweeps_out/paper_grid
n_trials: null                  # the whole grid
modalities:                     # the paper's three cases, by name
  proprio: ../configs/proprio.yaml                    # only proprioception
  vision_prop: ../configs/vision_prop.yaml            # vision as input
  vision_prop_flow: ../configs/vision_prop_flow.yaml  # vision as input and output (optical flow)
fixed:
  trainer.max_epochs: 20
  data.init_args.root: data/default
space:
  modality: {type: categorical, choices: [proprio, vision_prop, vision_prop_flow]}
  model.init_args.network.latent_dim: {type: categorical, choices: [16, 64, 128]}
  seed_everything: {type: categorical, choices: [0, 1, 2]}
mi:                             # Table 1, on the best checkpoint: MI(distance from centroid, force)
  split: test
  max_samples: 1000
  force_summary: total          # total force over the 20 links (or max)
  force: force                  # the force at t, for both spaces (or next_force)
  seed: 0
torch_threads: null             # torch.set_num_threads for the trials; 1 is much faster on a busy 2-core CPU
