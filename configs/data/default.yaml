# The paper-scale dataset: 500 episodes x 100 transitions = 50k samples, 40k of them for training.
# Every key of the scene is listed in vtp/sim/config.py with its unit and default; override any here.
episodes: 500
steps: 100
seed: 0
split_fractions: {train: 0.8, val: 0.1, test: 0.1}
shard_size: 1000
min_shards: 4
workers: 2
