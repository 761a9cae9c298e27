# Franka Research 3 (FR3) arm with the Franka Hand.
# Model: the FR3 URDF shipped by franky-sim (the robot the libfranka driver streams to);
# it includes the hand and two prismatic fingers, which the loader fixes at full opening.
name: fr3
description: Franka Research 3 + Franka Hand
urdf: python://franky_sim/assets/fr3.urdf
# Same kinematic tree and link naming as the Panda (prefix fr3_ instead of panda_): reuse the
# Panda SRDF's "never in collision"/"adjacent" pairs for the self-collision pair filter.
srdf: example-robot-data://robots/panda_description/srdf/panda.srdf
srdf_rename: {panda_: fr3_}
joints: [fr3_joint1, fr3_joint2, fr3_joint3, fr3_joint4, fr3_joint5, fr3_joint6, fr3_joint7]
flange_frame: fr3_link8
# TCP = fingertip centre: 0.1034 m from the flange along its z (Franka Hand datasheet /
# fr3_hand_tcp of the URDF), rotated -45° about z like fr3_hand so that tool y is the
# finger closing direction and tool z the approach direction.
tcp:
  name: tcp
  parent: fr3_link8
  xyz: [0.0, 0.0, 0.1034]
  rpy: [0.0, 0.0, -0.7853981633974483]
# franky-sim's start posture is [0, 0, 0, -1.57, 0, 1.57, 0.785]; this home (Franka "ready"
# pose, hand looking down above x≈0.3 m) is within the datasheet limits.
q_home: [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]
# Source: Franka Robotics, "Robot and interface specifications -> Limits for Franka Research 3"
# (https://frankaemika.github.io/docs/control_parameters.html#limits-for-franka-research-3),
# joint-space limits; the same values are libfranka's FR3 constants. Position range there is
# tighter than the URDF's (e.g. joint 1: ±2.7437 vs ±2.9007) -- the datasheet wins.
limits:
  q_min:    [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159]
  q_max:    [ 2.7437,  1.7837,  2.9007, -0.1518,  2.8065, 4.5169,  3.0159]
  qd_max:   [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26]
  qdd_max:  [10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
  qddd_max: [5000.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0]
# Franka Hand datasheet: stroke 80 mm (0.04 m per finger), continuous force 70 N (140 N max).
gripper:
  max_opening: 0.08
  force: 70.0
  max_force: 140.0
  speed: 0.05          # m/s closing speed used to time the grasp (datasheet: up to 0.05 m/s per finger)
  finger_joints: [fr3_finger_joint1, fr3_finger_joint2]
  finger_links: [fr3_leftfinger, fr3_rightfinger]
  pad_width: 0.017     # fingertip pad 17 mm wide (franky-sim's fr3.xml pad box, half-size 8.5 mm)
