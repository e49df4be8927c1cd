# 4 times data/default's training data in its scene (default.yaml's, seed 0): 1600 training episodes
# (160k samples), and validation and test splits of 50 episodes each, the size of data/default's, so
# that the learning curve's rows compare on test splits of one size (make data-x4).
episodes: 1700
steps: 100
seed: 0
split_fractions: {train: 0.941176471, val: 0.029411765, test: 0.029411765}
shard_size: 1000
min_shards: 4
workers: 2
