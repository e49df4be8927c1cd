# `vtp control --task avoid`: move the arm from its start to a goal pose (the tip 3-8 cm above the ground,
# clear of the boxes) with no finger link's force above 0.5 N on the way.
# Keys and units: vtp/control/config.py (ControlConfig, AvoidConfig, PlannerConfig).
task: avoid
episodes: 50
seed: 1                       # the data scene's episodes of seed 1: data/default used seed 0
max_steps: 40                 # 4 s at 10 Hz
scene: configs/data/default.yaml
controllers: [learned, random, reactive, privileged]
privileged_episodes: 10       # the simulator as the model is slow: the first 10 episodes
avoid:
  force_limit: 0.5
  goal_height: [0.03, 0.08]
  tolerance: [0.03, 0.01, 0.01]
  clearance: 0.03
  contact_weight: 0.0         # > 0: cost per link predicted in contact and step (a model with a contact head)
  proximity_weight: 0.0       # > 0: cost per link and step of (1 - d / proximity_margin)^2 for a link predicted d m from
  proximity_margin: 0.01      # a box after the step (a model with a next-distance or distance head); the weights
                              # measured: docs/results/control (foresight, next_distance); avoid_foresight.yaml uses them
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
