# A small dataset for quick fits and the grid sweep: 40 episodes x 100 transitions = 4000 samples.
# The same scene as default.yaml (the defaults of vtp/sim/config.py), just fewer episodes: an episode depends
# on (seed, episode) alone, so these are default.yaml's episodes 0-39.
episodes: 40
steps: 100
seed: 0
split_fractions: {train: 0.8, val: 0.1, test: 0.1}
shard_size: 400
min_shards: 4
workers: 2
