# A robomimic HDF5 file (e.g. lift/ph/image.hdf5: a Franka Panda, 84x84 images) as a vtp dataset.
#   vtp data import --format hdf5 image.hdf5 --mapping configs/import/robomimic_example.yaml --out data/lift
# robomimic has no contact sensor: no `force`, so the dataset has none (vtp's models then predict the next
# proprioception and, with flow, the camera's motion).
robot: Franka Panda, robomimic lift
control_hz: 20
proprio:
  keys: [robot0_joint_pos, robot0_gripper_qpos]   # 7 joints, then the 2 gripper fingers: concatenated
  units: {robot0_joint_pos: rad, robot0_gripper_qpos: m}
action:
  key: actions           # the operational-space controller's command, scaled to [-1, 1]
  units: "1"
image:
  key: agentview_image
  size: 64               # 84x84 resized; the image encoder halves it four times: a multiple of 16
flow: farneback          # robomimic holds no flow: computed from consecutive images
split: file              # mask/train and mask/valid; the test episodes are drawn from mask/train
split_fractions: {train: 0.8, val: 0.1, test: 0.1}
seed: 0
missing: refuse
