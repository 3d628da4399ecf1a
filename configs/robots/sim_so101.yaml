# SO-101 stand-in in MuJoCo (robots/descriptions/so101.xml, "new calibration": zero = middle of range),
# driven joint by joint from the operator's right arm angles (robots/retarget_jointmap.py).
# The robot's upper arm points up where the operator's hangs down: operator neutral pose
# (arm down, elbow 90 deg, forearm forward) -> robot upper arm vertical, forearm and hand horizontal.
name: sim_so101
type: sim
model: so101
joint_names: [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper]
lower_limits: [-1.91986, -1.74533, -1.69, -1.65806, -2.74385, -0.174533]
upper_limits: [1.91986, 1.74533, 1.69, 1.65806, 2.84121, 1.74533]
home: [0.0, -0.2438, 0.2831, -0.0881, 0.0, 0.0]
control_rate_hz: 200.0
actuation_lead_s: 0.02
retarget:
  mode: jointmap
  arm: right
  joint_map:
    - {source: shoulder_abduction, sign: 1.0}                 # pan: arm sweeps to the operator's right
    - {source: shoulder_flexion, sign: 1.0, offset: -0.2438}  # upper arm 13.97 deg from vertical at 0
    - {source: elbow_flexion, sign: 1.0, offset: -1.2885}     # links 73.82 deg apart at 0
    - {source: wrist_flexion, sign: 1.0, offset: -0.0881}     # hand 5.05 deg off the forearm at 0
    - {source: none}                                          # wrist roll: not observable from points
    - {source: gripper, sign: -1.0, scale: 1.2, offset: 1.2}  # operator grip 0 (open) .. 1 (closed) -> 1.2 .. 0 rad; closed without a grip channel
  workspace_center: [0.25, 0.0, 0.2]
  workspace_min: [0.0, -0.4, 0.01]
  workspace_max: [0.45, 0.4, 0.45]
safety:
  max_velocity: [3.0, 3.0, 3.0, 3.0, 3.0, 3.0]   # STS3215: ~4.7 rad/s unloaded at 7.4 V
  max_acceleration: [20.0, 20.0, 20.0, 20.0, 20.0, 20.0]
  max_step: 0.05
  hold_after_s: 0.25
  stop_after_s: 1.0
  startup_speed: 0.5
