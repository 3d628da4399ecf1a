# Universal Robots UR5e (e-Series) through ur_rtde: RTDE state at 500 Hz, motion by servoJ.
# Joint angles in UR's DH convention, as on the controller and in robots/descriptions/ur5e.xml (see sim.yaml).
# Try it without a robot: python -m sim.ur_controller --host 127.0.0.2 --model ur5e
name: ur5e
type: ur
model: ur5e
joint_names: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint, wrist_3_joint]
# UR5e: +-360 deg on every joint, elbow +-180 deg (self-collision).
lower_limits: [-6.283185, -6.283185, -3.141593, -6.283185, -6.283185, -6.283185]
upper_limits: [6.283185, 6.283185, 3.141593, 6.283185, 6.283185, 6.283185]
# Tool pointing down with the flange at workspace_center, the same pose as the sim robot.
home: [2.8413, -1.6593, 2.0135, -1.9248, -1.5709, -0.3002]
control_rate_hz: 500.0     # one servoJ per controller cycle (e-Series: 2 ms)
# servoJ follows a ramp about lookahead_time late (plus ~4/gain s of servo lag and one RTDE cycle):
# 0.1 s lookahead at gain 300 -> ~0.12 s, measured against sim/ur_controller.py by tests/test_ur.py.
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
  max_velocity: [3.14, 3.14, 3.14, 3.14, 3.14, 3.14]   # UR5e joint speed limit: 180 deg/s
  max_acceleration: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
  max_step: 0.01           # rad per 2 ms tick (5 rad/s), above max_velocity * dt; the backend refuses more
  hold_after_s: 0.25
  stop_after_s: 1.0
  startup_speed: 0.5
backend:
  host: 192.168.1.10       # the controller's IP (pendant: Settings > System > Network); --host overrides
  lookahead_time: 0.1      # s, servoJ smoothing, 0.03..0.2: less lag vs. smoother motion
  gain: 300                # servoJ proportional gain, 100..2000
  rtde_frequency: 500      # Hz, e-Series maximum
  stale_after_s: 0.1       # RTDE timestamp frozen this long (50 cycles) -> connection fault, stop commanding
  watchdog_hz: 0           # > 0: the controller ends the script when this PC makes no call for 1/watchdog_hz s
                           # (e.g. 10 on a real robot; a stopped script ends the session, so off here)
