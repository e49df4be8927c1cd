# Test fixture: 6 episodes x 12 transitions, 2 shards per split.
episodes: 6
steps: 12
seed: 0
shard_size: 12
min_shards: 2
workers: 1
sim:
  settle_steps: 200
