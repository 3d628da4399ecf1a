# Universal Robots UR5 (CB3, PolyScope 3.x) through ur_rtde: RTDE at 125 Hz, motion by servoJ.
# CB3 has no remote/local control setting. Emulator: python -m sim.ur_controller --host 127.0.0.2 --model ur5
name: ur5
type: ur
model: ur5e                # MuJoCo stand-in for IK: the UR5e model (UR5 links differ by < 3 cm)
joint_names: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint, wrist_3_joint]
# UR5 (CB3): +-360 deg on every joint; the elbow kept to +-180 deg as on the UR5e (self-collision).
lower_limits: [-6.283185, -6.283185, -3.141593, -6.283185, -6.283185, -6.283185]
upper_limits: [6.283185, 6.283185, 3.141593, 6.283185, 6.283185, 6.283185]
home: [2.8413, -1.6593, 2.0135, -1.9248, -1.5709, -0.3002]
control_rate_hz: 125.0     # one servoJ per CB3 controller cycle (8 ms)
# 0.1 s lookahead + ~4/gain servo lag + one 8 ms RTDE cycle.
actuation_lead_s: 0.12
retarget:
  mode: ik
  arm: right
  neutral_offset: [0.25, 0.0, -0.3]
  workspace_scale: 1.0
  workspace_center: [0.45, 0.0, 0.35]
  workspace_min: [0.2, -0.35, 0.05]
  workspace_max: [0.65, 0.35, 0.6]
  ee_site: ee_site
  orientation: false
safety:
  max_velocity: [3.14, 3.14, 3.14, 6.28, 6.28, 6.28]   # UR5: 180 deg/s base/shoulder/elbow, 360 deg/s wrists
  max_acceleration: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
  max_step: 0.06           # rad per 8 ms tick (7.5 rad/s), above max_velocity * dt
  hold_after_s: 0.25
  stop_after_s: 1.0
  startup_speed: 0.5
backend:
  host: 192.168.1.10
  lookahead_time: 0.1
  gain: 300
  rtde_frequency: 125      # Hz, CB3 maximum
  stale_after_s: 0.1       # 12 cycles at 125 Hz
  watchdog_hz: 0           # see ur5e.yaml
