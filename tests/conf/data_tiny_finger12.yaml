# Test fixture: configs/data/finger12.yaml's robot (12 links of 0.025 m, a 96x96 camera) at data_tiny.yaml's
# size: 6 episodes x 12 transitions, 2 shards per split.
episodes: 6
steps: 12
seed: 0
shard_size: 12
min_shards: 2
workers: 1
sim:
  settle_steps: 200
  finger:
    n_links: 12
    link_length: 0.025
  camera:
    size: 96
