# 4 times data/control's training data, in its scene (control.yaml's held presses, seed 0): 1600 training
# episodes (160k samples), and validation and test splits of 50 episodes each, the size of data/control's,
# for the closed loop with a model trained on the most data (make data-control-x4, make control-x4).
episodes: 1700
steps: 100
seed: 0
split_fractions: {train: 0.941176471, val: 0.029411765, test: 0.029411765}
shard_size: 1000
min_shards: 4
workers: 2
sim:
  policy:
    dwell_prob: 0.5
    dwell_steps: [5, 20]
    press_prob: 0.5
    press_depth: [0.0, 0.03]
