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
  contact_weight: 3.0         # > 0: cost per link predicted in contact and step (a model with a contact head);
                              # 1.0 gave 44-48% against 46-50% without, over 50 episodes
  proximity_weight: 10.0       # > 0: cost per link and step of (1 - d / proximity_margin)^2 for a link predicted d m from
  proximity_margin: 0.04      # a box (a model with a distance head); 3 with margin 0.03 gave 27/50 against 21/50
                              # without, over 50 episodes (docs/results/control/foresight)
planner:                      # PlaNet: 1000 candidates, 100 elites, 10 iterations, horizon 12
  candidates: 128
  elites: 16
  iterations: 3
  horizon: 8
  population_decay: 2
privileged:
  candidates: 12
  elites: 3
  iterations: 2
  horizon: 5
