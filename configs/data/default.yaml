# The paper-scale dataset: 500 episodes x 100 transitions = 50k samples, 40k of them for training.
# The scene is the defaults of vtp/sim/config.py (each key listed there with its unit): a finger that mostly
# meets 5-7 movable boxes, the ground only grazed. Override any key here; ground_heavy.yaml is a scene where the
# ground takes most of the force.
episodes: 500
steps: 100
seed: 0
split_fractions: {train: 0.8, val: 0.1, test: 0.1}
shard_size: 1000
min_shards: 4
workers: 2
