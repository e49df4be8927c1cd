# 8 times data/default's training data in its scene (default.yaml's, seed 0): 3200 training episodes
# (320k samples), and validation and test splits of 50 episodes each, the size of data/default's, so
# that the learning curve's rows compare on test splits of one size (make data-x8).
episodes: 3300
steps: 100
seed: 0
split_fractions: {train: 0.969696970, val: 0.015151515, test: 0.015151515}
shard_size: 1000
min_shards: 4
workers: 2
