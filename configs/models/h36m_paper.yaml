# Human3.6M reproduction of the paper's configuration (benchmark only: Human3.6M's licence
# forbids shipping anything trained on it). 25 fps expmap, the 54 moving dims in 18
# triplets, 49 encoder frames + 1 seed, 10-frame training horizon, per-frame encoder
# weights, 10 recurrent steps, 20 hidden units per bone, batch 16, Adam 1e-3, clip 5.
# Validation on S11 (never the S5 test windows). Evaluate with:
#   teleop eval --protocol h36m --metric both --checkpoint runs/h36m_paper/best.pt --out results/h36m_paper
name: h36m_paper
data:
  kind: h36m
  h36m_train: [S1, S6, S7, S8, S9]
  h36m_val: [S11]
model:
  hidden_per_bone: 20
  recurrent_steps: 10
  window: 49
  per_frame_weights: true
  share_limb_weights: true
  dropout: 0.1          # the official code's keep_prob=0.6 used as drop probability is a bug
  normalise_gates: true
steps: 20000
batch_size: 16
lr: 0.001
lr_decay: 1.0          # constant, as the paper
horizon: 10
max_horizon: 100
loss: bone_weighted
val_every: 500
checkpoint_every: 250
val_windows: 256
threads: 2
out_dir: runs/h36m_paper
