# `vtp control --task avoid_foresight`: avoid (avoid.yaml) scored with what a model with contact and
# next-distance heads foresees (vtp fit ... --model.init_args.network.heads.next_distance_weight 30), on a
# planning budget that fits the 10 Hz step. The cost was chosen on episodes of another seed than the ones it is
# scored on, and the budget keeps its success in less than half the rollouts (measured:
# docs/results/control/planning_time).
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
  contact_weight: 3.0         # per link predicted in contact and step (the contact head)
  proximity_weight: 10.0      # per link and step of (1 - d / proximity_margin)^2, d the next-distance head's
  proximity_margin: 0.04
planner:                      # PlaNet: 1000 candidates, 100 elites, 10 iterations, horizon 12
  candidates: 128
  elites: 16
  iterations: 3
  horizon: 6                  # 8 in avoid.yaml
  population_decay: 2         # iCEM's: 128, then 64, then 32 candidates
privileged:
  candidates: 12
  elites: 3
  iterations: 2
  horizon: 5
