# Data for the closed loop (`vtp control`, configs/control/): the paper-scale scene and walk of default.yaml,
# with held presses. Half the waypoints, once reached, are held for 5 to 20 intervals (0.5-2 s): the arm
# stands still pressed on a box or the ground, as the touch task must hold it, which the plain walk never does
# for more than a few steps (a learned model then predicts a held press's force near zero: docs/results/control).
# Seed 0: the boxes of data/default, episode for episode; control episodes come from seed 1.
episodes: 500
steps: 100
seed: 0
split_fractions: {train: 0.8, val: 0.1, test: 0.1}
shard_size: 1000
min_shards: 4
workers: 2
sim:
  policy:
    dwell_prob: 0.5
    dwell_steps: [5, 20]
    press_prob: 0.5
    press_depth: [0.0, 0.03]
