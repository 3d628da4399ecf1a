# SO-101 follower arm (TheRobotStudio / Hugging Face): six Feetech STS3215 servos on one bus (the
# Waveshare/Feetech USB board), driven joint by joint from the operator's right arm angles, with the
# same joint conventions, limits and joint map as its MuJoCo stand-in configs/robots/sim_so101.yaml
# (robots/descriptions/so101.xml, "new calibration": zero = middle of range).
#
# `teleop calibrate --robot so101` asks for the home pose below: upper arm vertical, forearm and
# hand horizontal, wrist roll centred, gripper closed; then for a nudge of every joint in its
# positive direction (the direction the joint angle grows in the MuJoCo model).
name: so101
type: feetech
model: so101
joint_names: [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper]
lower_limits: [-1.91986, -1.74533, -1.69, -1.65806, -2.74385, -0.174533]
upper_limits: [1.91986, 1.74533, 1.69, 1.65806, 2.84121, 1.74533]
home: [0.0, -0.2438, 0.2831, -0.0881, 0.0, 0.0]
control_rate_hz: 100.0
# STS3215 at P = 32 lags a ramp by ~35 ms; plus half a 10 ms cycle of bus/command delay.
actuation_lead_s: 0.04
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
safety:
  max_velocity: [3.0, 3.0, 3.0, 3.0, 3.0, 3.0]   # STS3215: ~4.7 rad/s unloaded at 7.4 V
  max_acceleration: [20.0, 20.0, 20.0, 20.0, 20.0, 20.0]
  max_step: 0.05          # rad per 10 ms tick (5 rad/s), above max_velocity * dt
  hold_after_s: 0.25
  stop_after_s: 1.0
  startup_speed: 0.5
backend:
  port: /dev/ttyACM0      # better: the stable /dev/serial/by-id/usb-1a86_... link; `--port` overrides
  baudrate: 1000000       # STS3215 factory default
  ids: [1, 2, 3, 4, 5, 6]
  models: [sts3215, sts3215, sts3215, sts3215, sts3215, sts3215]
  return_delay_us: 0      # factory 500 us per reply
  timeout_ms: 50          # reply window beyond wire time, as LeRobot patches the SDK's too-short one
  retries: 2              # these buses occasionally return a corrupted status packet; 3 in a row stop the arm
  profile_velocity: 0.0   # rad/s; 0 = servo maximum (the safety layer limits speed)
  profile_acceleration: 0.0
  calibration: ""         # "" = ~/.config/stlie/calibration/so101.yaml when present
