# Koch v1.1 follower arm: Dynamixel XL430-W250 (pan, lift, elbow) and XL330-M288 (wrist, roll, gripper)
# on one Protocol 2.0 bus (U2D2 or similar USB adapter), driven joint by joint from the operator's
# right arm angles (robots/retarget_jointmap.py).
#
# Joint zero (the home pose `teleop calibrate --robot koch` asks for): upper arm vertical, forearm
# horizontal pointing forward, hand in line with the forearm, wrist roll centred, gripper closed.
# Positive directions, to show during calibration: shoulder_pan sweeps the arm to its right;
# shoulder_lift tilts the upper arm forward; elbow_flex folds the forearm up towards the upper arm;
# wrist_flex bends the hand the way the elbow flexes; wrist_roll clockwise seen from behind; gripper opens.
# Without a calibration file the servos' centre tick (2048) is taken as joint zero (backend.offsets).
name: koch
type: dynamixel
model: ""
joint_names: [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper]
lower_limits: [-1.91986, -1.74533, -1.5708, -1.65806, -2.74385, -0.174533]
upper_limits: [1.91986, 1.74533, 1.48353, 1.65806, 2.74385, 1.74533]
home: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
control_rate_hz: 100.0
# XL430/XL330 at the factory position gains lag a ramp by ~30 ms; plus half a 10 ms cycle of bus/command delay.
actuation_lead_s: 0.035
retarget:
  mode: jointmap
  arm: right
  joint_map:
    - {source: shoulder_abduction, sign: 1.0}             # pan: arm sweeps to the operator's right
    - {source: shoulder_flexion, sign: 1.0}               # arm down (operator) <-> upper arm vertical (robot)
    - {source: elbow_flexion, sign: 1.0, offset: -1.5708} # operator elbow at 90 deg <-> forearm horizontal
    - {source: wrist_flexion, sign: 1.0}
    - {source: none}                                      # wrist roll: not observable from points; held at 0
    - {source: gripper, sign: -1.0, scale: 1.2, offset: 1.2}  # operator grip 0 (open) .. 1 (closed) -> 1.2 .. 0 rad; closed without a grip channel
safety:
  max_velocity: [3.0, 3.0, 3.0, 4.0, 4.0, 4.0]   # XL430-W250: ~6 rad/s unloaded at 12 V; XL330-M288 ~10 rad/s at 5 V
  max_acceleration: [20.0, 20.0, 20.0, 25.0, 25.0, 25.0]
  max_step: 0.05          # rad per 10 ms tick (5 rad/s), above max_velocity * dt
  hold_after_s: 0.25
  stop_after_s: 1.0
  startup_speed: 0.5
backend:
  port: /dev/ttyUSB0      # better: the stable /dev/serial/by-id/usb-FTDI_... link; `--port` overrides
  baudrate: 1000000       # factory default is 57600: set the servos to 1 Mbps once with the ROBOTIS tools
  ids: [1, 2, 3, 4, 5, 6]
  models: [xl430-w250, xl430-w250, xl430-w250, xl330-m288, xl330-m288, xl330-m288]
  return_delay_us: 0      # factory 500 us per reply; 0 saves ~3 ms per 6-servo sync read
  timeout_ms: 34          # reply window beyond wire time (the SDK's own 2 x 16 ms + 2 ms)
  retries: 2              # a lost or corrupted reply is read again; 3 in a row stop the arm naming the servo
  profile_velocity: 0.0   # rad/s; 0 = servo maximum (the safety layer limits speed)
  profile_acceleration: 0.0
  fast_sync_read: false   # needs firmware with Fast Sync Read (XL430 v45+, XL330 v46+)
  calibration: ""         # "" = ~/.config/stlie/calibration/koch.yaml when present
