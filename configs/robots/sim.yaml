# Default simulated robot: a UR5e stand-in in MuJoCo (robots/descriptions/ur5e.xml), driven by IK
# from the operator's right wrist. Joint angles are UR's DH convention, as on the controller.
name: sim
type: sim
model: ur5e
joint_names: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint, wrist_3_joint]
# UR5e: +-360 deg on every joint, elbow limited to +-180 deg (self-collision), as UR's own configs do.
lower_limits: [-6.283185, -6.283185, -3.141593, -6.283185, -6.283185, -6.283185]
upper_limits: [6.283185, 6.283185, 3.141593, 6.283185, 6.283185, 6.283185]
# Tool pointing down with the flange at workspace_center (0.45, 0, 0.35) m.
home: [2.8413, -1.6593, 2.0135, -1.9248, -1.5709, -0.3002]
control_rate_hz: 200.0
actuation_lead_s: 0.02   # the simulated servos lag a ramp by ~17 ms
retarget:
  mode: ik
  arm: right
  neutral_offset: [0.25, 0.0, -0.3]   # right wrist - shoulder with the elbow at 90 deg, forearm forward
  workspace_scale: 1.0
  workspace_center: [0.45, 0.0, 0.35]
  workspace_min: [0.2, -0.35, 0.05]
  workspace_max: [0.65, 0.35, 0.6]
  ee_site: ee_site
  orientation: false
safety:
  max_velocity: [3.14, 3.14, 3.14, 3.14, 3.14, 3.14]   # UR5e joint speed limit: 180 deg/s
  max_acceleration: [30.0, 30.0, 30.0, 30.0, 30.0, 30.0]   # servoJ-style streaming; UR5e joints manage far more
  max_step: 0.02          # rad per 5 ms tick (4 rad/s), above max_velocity * dt
  hold_after_s: 0.25
  stop_after_s: 1.0
  startup_speed: 1.0
