# `vtp control --task touch_smooth`: touch (touch.yaml) with five times its effort weight, so that the planner holds
# still unless the model predicts a clear gain. Chosen on episodes of another seed than the ones it is scored on
# (measured with the models of PlaNet's loop: docs/results/control, "PlaNet's loop").
# Keys and units: vtp/control/config.py (ControlConfig, TouchConfig, PlannerConfig).
task: touch
episodes: 50
seed: 1                       # the data scene's episodes of seed 1: data/default used seed 0
max_steps: 50                 # 5 s at 10 Hz
scene: configs/data/default.yaml
controllers: [learned, random, reactive, privileged]
privileged_episodes: 10       # the simulator as the model is slow: the first 10 episodes
touch:
  link: 19                    # the tip
  target_force: 0.5
  tolerance: 0.2
  hold_steps: 10
  other_limit: 0.5
  max_box_top: 0.13           # the heaviest box whose top the tip can pass over
  contact_weight: 0.0         # > 0: cost per step of the tip predicted out of contact (a model with a contact head)
  action_weight: 1.0          # per squared action (each axis in units of its largest step); touch.yaml: 0.2
planner:                      # PlaNet: 1000 candidates, 100 elites, 10 iterations, horizon 12
  candidates: 128
  elites: 16
  iterations: 3
  horizon: 8
privileged:
  candidates: 12
  elites: 3
  iterations: 2
  horizon: 5
