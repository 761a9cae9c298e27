# Work cell: Franka Research 3 + Franka Hand beside the demo bed
# (sp_motion.cell.WorkCell; docs in sp_motion/cell.py).
# Base frame = world, soil plane z = 0. The bed (pick region) is the demo scene's:
# x 0.35-0.65 m, y -0.2..0.2 m. The crate stands on the soil to the robot's right, 11 cm clear of
# the bed (outside 0.52 x 0.38 m, x 0.06-0.58 m, y -0.69..-0.31 m). Inner 0.50 x 0.36 m: the
# 0.40 x 0.30 m crate it replaces was full after 4-5 of the (conservative) tuber bodies, the reason
# for 15 of the 191 visible tubers left on the bed on trial seeds 0-39 (3 with this one).
robot: fr3
ground_z: 0.0
pick_region:
  x: [0.35, 0.65]
  y: [-0.2, 0.2]
crate:
  # world_T_crate: origin at the centre of the inner floor (0.01 m floor on the soil), z up
  pose:
  - [1.0, 0.0, 0.0, 0.32]
  - [0.0, 1.0, 0.0, -0.50]
  - [0.0, 0.0, 1.0, 0.01]
  - [0.0, 0.0, 0.0, 1.0]
  inner_size: [0.50, 0.36, 0.12]   # inside x, y; z = wall height above the inner floor
  wall_thickness: 0.01
  floor_thickness: 0.01
place:
  # 3 x 3 drop points; 0.08 m from the inner walls keeps the open fingers and the hand (closing
  # along the crate's x) more than 1 cm clear of the walls at the release
  grid: [3, 3]
  wall_clearance: 0.08
  drop_height: 0.25      # TCP above the inner floor where the straight place line starts (walls 0.12 m)
  release_height: 0.10   # TCP above the inner floor where the gripper opens
home: null               # null = the robot's q_home
T_base_camera: null
