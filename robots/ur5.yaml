# Universal Robots UR5 (CB3) with example-robot-data's simple parallel gripper.
# Base: base_link at the world origin on the soil plane z = 0 (world = base), like the Franka
# arms. From q_home the tool points straight down above x≈0.45 m, y≈0, and the whole demo bed
# (x 0.35-0.65, y ±0.2, z 0.02-0.05, top-down) is reachable (tests/test_plan.py checks it).
name: ur5
description: Universal Robots UR5 + parallel gripper (example-robot-data)
urdf: example-robot-data://robots/ur_description/urdf/ur5_gripper.urdf
srdf: example-robot-data://robots/ur_description/srdf/ur5_gripper.srdf
joints: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint, wrist_3_joint]
flange_frame: tool0
# The gripper's fingers are boxes at tool0 x = ±0.03 reaching z = 0.06: fingertip centre at
# z = 0.05; they close along tool0 x, so tool y = tool0 x (rotate -90° about z).
tcp:
  name: tcp
  parent: tool0
  xyz: [0.0, 0.0, 0.05]
  rpy: [0.0, 0.0, -1.5707963267948966]
q_home: [-0.245, -1.687, 1.761, -1.6448, -1.5708, -0.245]
# Source: Universal Robots UR5 technical specifications (CB3 datasheet): working range ±360°
# on every joint, max joint speed 180°/s (π rad/s) on every joint, tool speed 1 m/s.
# Position range here is the URDF's ±π (the joint_limited variant used by planners: it keeps
# IK away from 2π-equivalent branches). UR publishes no joint acceleration or jerk limits:
# 8 rad/s² is an ASSUMED conservative value (URScript's movej default is a = 1.4 rad/s²; lower
# it with PlanConfig.acceleration_scaling), the jerk likewise assumed, for jerk-aware consumers.
limits:
  q_min:    [-3.14159265, -3.14159265, -3.14159265, -3.14159265, -3.14159265, -3.14159265]
  q_max:    [ 3.14159265,  3.14159265,  3.14159265,  3.14159265,  3.14159265,  3.14159265]
  qd_max:   [3.14159265, 3.14159265, 3.14159265, 3.14159265, 3.14159265, 3.14159265]
  qdd_max:  [8.0, 8.0, 8.0, 8.0, 8.0, 8.0]
  qddd_max: [400.0, 400.0, 400.0, 400.0, 400.0, 400.0]
# The URDF gripper is a fixed 6 cm jaw; the values follow a Robotiq 2F-85 (datasheet: stroke
# 85 mm, grip force 20-235 N), the usual UR5 parallel gripper.
gripper:
  max_opening: 0.085
  force: 100.0
  max_force: 235.0
  speed: 0.15
  finger_joints: []
  finger_links: [tool0]
  pad_width: 0.022     # assumed fingertip width (this cell models no particular gripper; about a Robotiq 2F-85 pad)
