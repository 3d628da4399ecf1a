# The shipped teleoperation model: an arm-centred ST-HRN (torso + both arms) on the
# bone-to-bone so(3) representation of 3D arm keypoints, 25 Hz.
# Data: the CMU training split (arm keypoints from forward kinematics), the assembly
# recordings (MIT) and motion the project generates, all licensed for shipping.
# Human3.6M is never used here.
# Train from scratch (2 CPU cores, < 60 min):  teleop train configs/models/arm_sthrn.yaml --export stlie/checkpoints/arm_sthrn.pt
name: arm_sthrn
data:
  kind: arm
  rate_hz: 25.0
  assembly: true
  assembly_rate_hz: 30.0
  assembly_val_task: 4
  mirror: true
  generated_minutes: 60   # project-generated tabletop motion (seeds 1-60; the demo is seed 0)
model:
  hidden_per_bone: 16
  recurrent_steps: 4
  window: 24           # ~1 s of history (+1 seed frame)
  per_frame_weights: false
  # Our options, measured on the arm validation split (README, "Shipped model"): the paper's
  # decoder (mean-pooled init, position residual) never beat zero velocity there.
  decoder_init: last
  decoder_velocity: true
  residual: velocity
  dropout: 0.1
steps: 1500
batch_size: 32
lr: 0.002
lr_decay: 0.05
horizon: 26           # 1.04 s: covers 1000 ms latency plus the actuation lead
max_horizon: 50
loss: bone_weighted
input_noise: 0.0
horizon_weighting: inverse_zero_velocity   # every horizon frame counts as much as zero velocity's error there
weight_decay: 0.0001
val_every: 100
checkpoint_every: 250
val_windows: 256
threads: 2
out_dir: runs/arm_sthrn
