# The README's main job: 50 episodes x 80 transitions = 4000 samples (about 2 min on 2 cores).
episodes: 50
steps: 80
seed: 0
split_fractions: {train: 0.8, val: 0.1, test: 0.1}
shard_size: 400
min_shards: 4
workers: 2
