# Work cell: UR5 + parallel gripper (example-robot-data) beside the demo bed
# (sp_motion.cell.WorkCell; docs in sp_motion/cell.py).
# Base frame = world, soil plane z = 0. The bed (pick region) is the demo scene's:
# x 0.35-0.65 m, y -0.2..0.2 m. The crate stands on the soil to the robot's right, 11 cm clear of
# the bed (outside 0.42 x 0.32 m, x 0.09-0.51 m, y -0.63..-0.31 m). Inner 0.40 x 0.30 m, as fr3_bed's:
# the 0.30 x 0.25 m crate it replaces was full after 2-4 of the (conservative) tuber bodies.
robot: ur5
ground_z: 0.0
pick_region:
  x: [0.35, 0.65]
  y: [-0.2, 0.2]
crate:
  # world_T_crate: origin at the centre of the inner floor (0.01 m floor on the soil), z up
  pose:
  - [1.0, 0.0, 0.0, 0.3]
  - [0.0, 1.0, 0.0, -0.47]
  - [0.0, 0.0, 1.0, 0.01]
  - [0.0, 0.0, 0.0, 1.0]
  inner_size: [0.40, 0.30, 0.12]   # inside x, y; z = wall height above the inner floor
  wall_thickness: 0.01
  floor_thickness: 0.01
place:
  # 3 x 2 drop points; 0.08 m from the inner walls keeps the open fingers and the hand (closing
  # along the crate's x) more than 1 cm clear of the walls at the release
  grid: [3, 2]
  wall_clearance: 0.08
  drop_height: 0.25      # TCP above the inner floor where the straight place line starts (walls 0.12 m)
  release_height: 0.10   # TCP above the inner floor where the gripper opens
home: null               # null = the robot's q_home
T_base_camera: null
