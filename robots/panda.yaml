# Franka Emika Panda (FER) arm with the Franka Hand, from example-robot-data 6.0.0.
name: panda
description: Franka Emika Panda + Franka Hand (example-robot-data)
urdf: example-robot-data://robots/panda_description/urdf/panda.urdf
# Same links as panda.urdf but spheres/capsules as collision geometry: much cheaper distances.
collision_urdf: example-robot-data://robots/panda_description/urdf/panda_collision.urdf
srdf: example-robot-data://robots/panda_description/srdf/panda.srdf
joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
flange_frame: panda_link8
# TCP = fingertip centre, 0.1034 m from the flange (Franka Hand datasheet), tool y = closing.
tcp:
  name: tcp
  parent: panda_link8
  xyz: [0.0, 0.0, 0.1034]
  rpy: [0.0, 0.0, -0.7853981633974483]
# Franka "ready" pose (q = 0 violates joint 4's range).
q_home: [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]
# Source: Franka Emika, "Robot and interface specifications -> Limits for Panda"
# (https://frankaemika.github.io/docs/control_parameters.html#limits-for-panda), joint space.
limits:
  q_min:    [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
  q_max:    [ 2.8973,  1.7628,  2.8973, -0.0698,  2.8973,  3.7525,  2.8973]
  qd_max:   [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]
  qdd_max:  [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
  qddd_max: [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]
# Franka Hand datasheet: stroke 80 mm, continuous force 70 N (140 N max).
gripper:
  max_opening: 0.08
  force: 70.0
  max_force: 140.0
  speed: 0.05
  finger_joints: [panda_finger_joint1, panda_finger_joint2]
  finger_links: [panda_leftfinger, panda_rightfinger]
  pad_width: 0.017     # fingertip pad 17 mm wide (the same Franka Hand as the FR3)
