# The DCT-MLP forecaster (stlie/models/dctmlp.py, the siMLPe idea written for this project's
# bone-to-bone so(3) arm representation): same data, rate and validation split as arm_sthrn.
# Train from scratch (2 CPU cores, about 20 minutes):  teleop train configs/models/arm_dctmlp.yaml --export stlie/checkpoints/arm_dctmlp.pt
name: arm_dctmlp
data:
  kind: arm
  rate_hz: 25.0
  assembly: true
  assembly_rate_hz: 30.0
  assembly_val_task: 4
  mirror: true
  generated_minutes: 60
  # Each source's share of the training windows. In proportion to length the generated hour
  # would be 87% of them and the 3 minutes of CMU training mocap 5%: real motion weighted up.
  source_weights: {cmu: 1.0, assembly: 1.0, generated: 2.0}
model:
  kind: dctmlp
  window: 49            # 50 observed frames (2 s): a gesture's last cycle fits in it
  width: 64
  blocks: 16
  dropout: 0.0
  # Two networks, the forecast their mean; each trains on its own batches and loss, as two runs
  # would (session 15: the CMU wrist error at 400 ms 236 against 242 mm for one network, cross-fitted).
  members: 2
steps: 6000
batch_size: 64
lr: 0.001
lr_decay: 0.02
horizon: 28           # 1.12 s: 1000 ms latency plus the actuation lead and margin
max_horizon: 112
loss: bone_weighted
position_weight: 10.0
# ...one member with the position loss at 10 and one at 40: differently weighted, they err differently
member_position_weights: [10.0, 40.0]
horizon_weighting: inverse_zero_velocity
time_scale: 1.25
input_noise: 0.01
input_dropout: 0.1
short_history: 0.2    # forecasts from 0.2 s of history (edge-padded) instead of waiting 2 s for a full window
weight_decay: 0.0001
val_every: 250
# best.pt: the checkpoint whose wrist error against holding (80-1000 ms, per validation source) is
# lowest, not the lowest validation loss (stlie/training/selection.py)
select_by: wrist_vs_hold
checkpoint_every: 250
val_windows: 512
threads: 2
out_dir: runs/arm_dctmlp
