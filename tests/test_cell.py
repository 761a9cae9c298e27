"""Work cells (sp_motion.cell): the bundled cells, their geometry, collision boxes and validation."""

import copy
import math

import numpy as np
import pinocchio as pin
import pytest

from sp_motion.cell import DROP_CLEARANCE, WorkCell, available_cells, cells_dir, load_cell
from sp_motion.collision import CollisionChecker
from sp_motion.errors import InputError
from sp_motion.ik import solve_ik
from sp_motion.robot import load_robot

BUNDLED = ["fr3_bed", "panda_bed", "ur5_bed"]


def _rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rotated_cell(deg: float = 30.0) -> WorkCell:
    d = load_cell("fr3_bed").to_dict()
    T = np.eye(4)
    T[:3, :3] = _rot_z(deg)
    T[:3, 3] = [0.25, -0.5, 0.02]
    d["crate"]["pose"] = T.tolist()
    return WorkCell.from_dict(d)


def test_bundled_cells_listed_and_found():
    assert set(BUNDLED) <= set(available_cells())
    for name in BUNDLED:
        assert (cells_dir() / f"{name}.yaml").is_file()
    with pytest.raises(InputError, match=r"^unknown work cell 'nope'; available: .*fr3_bed"):
        load_cell("nope")
    cell = load_cell("fr3_bed")
    assert load_cell(cell) is cell


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_cell_loads_and_reaches(name):
    cell = load_cell(name)
    assert cell.source == str(cells_dir() / f"{name}.yaml")
    robot = cell.load_robot()
    assert robot.name == name.split("_")[0] == cell.robot
    cell.check_reach(robot)
    load_cell(name, robot=robot)  # the same check through load_cell
    np.testing.assert_array_equal(cell.q_home(robot), robot.q_home)
    # the bed is the demo scene's, the crate is off it and stands on the soil
    assert cell.pick_region.x == [0.35, 0.65] and cell.pick_region.y == [-0.2, 0.2]
    assert cell.crate_pose().translation[2] - cell.crate.floor_thickness >= cell.ground_z - 1e-9


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_cell_place_postures_clear_the_crate(name):
    """A top-down place is feasible: at every drop and release point the IK posture keeps the
    checker's margin (1 cm) to the crate and the ground, open fingers included."""
    cell = load_cell(name)
    robot = cell.load_robot()
    cc = CollisionChecker(robot, ground_z=cell.ground_z)
    cell.add_to(cc)
    for k in range(cell.n_places):
        q = solve_ik(robot, cell.place_pose(k), cell.q_home(robot))
        assert not cc.in_collision(q), (k, str(cc.min_distance(q)))
        q = solve_ik(robot, cell.place_pose(k, release=True), q)
        assert not cc.in_collision(q), (k, str(cc.min_distance(q)))


@pytest.mark.parametrize("cell", [load_cell("fr3_bed"), _rotated_cell()], ids=["bundled", "rotated"])
def test_place_points_on_the_grid_inside_the_floor(cell):
    pts = cell.place_points()
    nx, ny = cell.place.grid
    assert pts.shape == (nx * ny, 3)
    M = cell.crate_pose()
    local = (pts - M.translation) @ M.rotation  # crate frame
    sx, sy, _ = cell.crate.inner_size
    c = cell.place.wall_clearance
    np.testing.assert_allclose(local[:, 2], cell.place.release_height, atol=1e-12)
    assert np.all(np.abs(local[:, 0]) <= sx / 2 - c + 1e-12)
    assert np.all(np.abs(local[:, 1]) <= sy / 2 - c + 1e-12)
    # the outermost points are exactly wall_clearance from the walls; order: x fastest from -x -y
    np.testing.assert_allclose(local[0, :2], [-sx / 2 + c, -sy / 2 + c], atol=1e-12)
    np.testing.assert_allclose(local[-1, :2], [sx / 2 - c, sy / 2 - c], atol=1e-12)
    assert local[1, 0] > local[0, 0] and local[1, 1] == pytest.approx(local[0, 1])
    assert len({tuple(np.round(p, 9)) for p in pts}) == nx * ny
    # drop points: the same grid at drop height; k wraps around
    for k in range(2 * cell.n_places + 1):
        d = cell.drop_point(k)
        np.testing.assert_allclose(d - pts[k % cell.n_places],
                                   M.rotation[:, 2] * (cell.place.drop_height - cell.place.release_height),
                                   atol=1e-12)
        np.testing.assert_allclose(cell.release_point(k), pts[k % cell.n_places])
    # top-down place poses: tool z down, closing (tool y) along the crate's x
    for flip in (False, True):
        R = cell.place_pose(0, flip=flip).rotation
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-12)
        np.testing.assert_allclose(R[:, 1], M.rotation[:, 0] * (-1 if flip else 1), atol=1e-12)


def test_single_point_grid_is_the_centre():
    d = load_cell("fr3_bed").to_dict()
    d["place"]["grid"] = [1, 1]
    cell = WorkCell.from_dict(d)
    M = cell.crate_pose()
    np.testing.assert_allclose(cell.place_points(), [M.translation + [0, 0, cell.place.release_height]])


@pytest.mark.parametrize("cell", [load_cell("fr3_bed"), _rotated_cell()], ids=["bundled", "rotated"])
def test_crate_boxes_enclose_the_inner_volume(cell):
    boxes = cell.crate_boxes()
    assert [b[0] for b in boxes] == ["crate_floor", "crate_wall_+x", "crate_wall_-x", "crate_wall_+y",
                                     "crate_wall_-y"]
    M = cell.crate_pose()
    sx, sy, h = cell.crate.inner_size
    t, f = cell.crate.wall_thickness, cell.crate.floor_thickness
    inner_lo, inner_hi = np.array([-sx / 2, -sy / 2, 0.0]), np.array([sx / 2, sy / 2, h])
    aabbs = []
    for _name, size, placement in boxes:
        local = M.inverse() * placement  # boxes are axis-aligned in the crate frame
        np.testing.assert_allclose(local.rotation, np.eye(3), atol=1e-12)
        lo, hi = local.translation - size / 2, local.translation + size / 2
        overlap = np.clip(np.minimum(hi, inner_hi) - np.maximum(lo, inner_lo), 0, None)
        assert np.prod(overlap) < 1e-15, _name  # never inside the inner volume (touching its faces)
        aabbs.append((lo, hi))
    # the outside: the outer size, from the floor bottom to the wall top
    lo = np.min([a[0] for a in aabbs], axis=0)
    hi = np.max([a[1] for a in aabbs], axis=0)
    np.testing.assert_allclose(lo, [-sx / 2 - t, -sy / 2 - t, -f], atol=1e-12)
    np.testing.assert_allclose(hi, [sx / 2 + t, sy / 2 + t, h], atol=1e-12)

    def covered(p):
        return any(np.all(p >= a[0] - 1e-12) and np.all(p <= a[1] + 1e-12) for a in aabbs)

    # every point just outside the inner volume's floor and four sides (up to the wall top) is
    # inside a box: nothing can reach the inner volume except from above
    g = np.random.default_rng(0)
    e = min(t, f) / 2
    for _ in range(400):
        u = g.uniform(inner_lo, inner_hi)
        for axis, side in ((2, -1), (0, -1), (0, 1), (1, -1), (1, 1)):
            p = u.copy()
            p[axis] = (inner_lo if side < 0 else inner_hi)[axis] + side * e
            assert covered(p), (axis, side, p)
    # and the same with coal: each box is disjoint from a box slightly inside the inner volume
    import coal

    shrink = 1e-4
    inner = coal.Box(*(inner_hi - inner_lo - 2 * shrink))
    inner_T = M * pin.SE3(np.eye(3), (inner_lo + inner_hi) / 2)
    for _name, size, placement in boxes:
        req, res = coal.DistanceRequest(), coal.DistanceResult()
        d = coal.distance(coal.Box(*size), coal.Transform3s(placement.rotation, placement.translation),
                          inner, coal.Transform3s(inner_T.rotation, inner_T.translation), req, res)
        assert d == pytest.approx(shrink, abs=1e-6), _name


def test_add_to_checker_and_hand_in_a_wall_collides():
    cell = load_cell("fr3_bed")
    robot = load_robot("fr3")
    cc = CollisionChecker(robot)
    before = set(cc.objects)
    names = cell.add_to(cc)
    assert len(names) == 5 and set(cc.objects) - before == set(names)
    # TCP top-down in the middle of the -y wall, half way up: the hand is inside the wall
    name, size, wall = next(b for b in cell.crate_boxes() if b[0] == "crate_wall_-y")
    target = pin.SE3(cell.place_rotation(), wall.translation)
    q = solve_ik(robot, target, robot.q_home)
    assert cc.in_collision(q)
    assert "crate_wall_-y" in str(cc.min_distance(q))
    # the same posture is free without the crate
    for n in names:
        cc.remove_object(n)
    assert not cc.in_collision(q)
    # a margin of its own, and a prefix
    names = cell.add_to(cc, margin=0.0, prefix="box")
    assert names[0] == "box_floor" and len(set(cc.objects) - before) == 5


def test_yaml_round_trip(tmp_path):
    cell = _rotated_cell()
    cell.home = [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]
    cell.T_base_camera = np.eye(4).tolist()
    p = tmp_path / "cell.yaml"
    cell.to_yaml(p)
    back = WorkCell.from_yaml(p)
    assert back.to_dict() == cell.to_dict()
    assert back.source == str(p)
    np.testing.assert_allclose(back.place_points(), cell.place_points())
    assert load_cell(p).to_dict() == cell.to_dict()
    for name in BUNDLED:  # the bundled files are what to_yaml writes, less the comments
        c = load_cell(name)
        c.to_yaml(tmp_path / f"{name}.yaml")
        assert WorkCell.from_yaml(tmp_path / f"{name}.yaml").to_dict() == c.to_dict()


def test_home_must_fit_the_robot():
    robot = load_robot("fr3")
    d = load_cell("fr3_bed").to_dict()
    d["home"] = [0.0] * 6
    with pytest.raises(InputError) as e:
        WorkCell.from_dict(d, "c.yaml").q_home(robot)
    assert str(e.value) == "c.yaml: home: has 6 joint positions, fr3 has 7"
    d["home"] = [0.0] * 7  # joints 4 and 6 of the FR3 cannot be 0
    with pytest.raises(InputError) as e:
        WorkCell.from_dict(d, "c.yaml").q_home(robot)
    assert str(e.value) == "c.yaml: home: outside the joint limits of fr3 at ['fr3_joint4', 'fr3_joint6']"


def test_crate_out_of_reach():
    robot = load_robot("fr3")
    d = load_cell("fr3_bed").to_dict()
    d["crate"]["pose"][1][3] = -1.3
    cell = WorkCell.from_dict(d, "far.yaml")
    p = cell.drop_point(0)
    with pytest.raises(InputError) as e:
        cell.check_reach(robot)
    assert str(e.value) == (f"far.yaml: crate: drop point 0 at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m "
                            "is out of reach of fr3")
    assert p[1] == pytest.approx(-1.3 - (0.36 / 2 - 0.08))  # the -y row of the 3 x 3 grid
    with pytest.raises(InputError, match="out of reach of fr3"):
        load_cell(cell, robot=robot)


def _set(path, value):
    def mod(d):
        *keys, last = path
        for k in keys:
            d = d[k]
        d[last] = value
    return mod


def _pose(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T.tolist()


BAD = [
    ("negative inner size", _set(["crate", "inner_size"], [-0.3, 0.25, 0.12]),
     "crate.inner_size[0]: must be greater than 0, got -0.3"),
    ("zero wall height", _set(["crate", "inner_size"], [0.3, 0.25, 0.0]),
     "crate.inner_size[2]: must be greater than 0, got 0.0"),
    ("zero wall thickness", _set(["crate", "wall_thickness"], 0.0),
     "crate.wall_thickness: must be greater than 0, got 0.0"),
    ("negative floor", _set(["crate", "floor_thickness"], -0.01),
     "crate.floor_thickness: must be greater than 0, got -0.01"),
    ("grid does not fit", _set(["place", "wall_clearance"], 0.19),
     "place.wall_clearance: 0.19 m from each wall leaves no room for the drop grid in the crate's inner "
     "y size 0.36 m (needs 2 × wall_clearance < 0.36 m)"),
    ("empty grid", _set(["place", "grid"], [0, 2]),
     "place.grid[0]: must be greater than or equal to 1, got 0"),
    ("release above drop", _set(["place", "release_height"], 0.3),
     "place.release_height: 0.3 m must be below drop_height (0.25 m): the place line goes down to the release"),
    ("release on the floor", _set(["place", "release_height"], 0.0),
     "place.release_height: must be greater than 0, got 0.0"),
    ("drop below the wall top", _set(["place", "drop_height"], 0.16),
     f"place.drop_height: 0.16 m must be at least the wall height 0.12 m + {DROP_CLEARANCE:g} m above the "
     "inner floor (the place line starts clear above the walls)"),
    ("crate on the bed", _set(["crate", "pose"], _pose(np.eye(3), [0.3, -0.3, 0.01])),
     "crate.pose: the crate (0.52 × 0.38 m outside, centred at (0.3, -0.3) m) overlaps the pick region "
     "x [0.35, 0.65] m, y [-0.2, 0.2] m"),
    ("turned crate corner on the bed", _set(["crate", "pose"], _pose(_rot_z(45), [0.3, -0.45, 0.01])),
     "crate.pose: the crate (0.52 × 0.38 m outside, centred at (0.3, -0.45) m) overlaps the pick region "
     "x [0.35, 0.65] m, y [-0.2, 0.2] m"),
    ("crate below the ground", _set(["crate", "pose"], _pose(np.eye(3), [0.3, -0.45, 0.0])),
     "crate.pose: the crate's floor bottom at z = -0.01 m is below the ground (ground_z 0 m)"),
    ("ground above the crate", _set(["ground_z"], 0.05),
     "crate.pose: the crate's floor bottom at z = 0 m is below the ground (ground_z 0.05 m)"),
    ("empty pick region x", _set(["pick_region", "x"], [0.6, 0.3]),
     "pick_region.x: is empty: min 0.6 m must be below max 0.3 m"),
    ("empty pick region y", _set(["pick_region", "y"], [0.2, 0.2]),
     "pick_region.y: is empty: min 0.2 m must be below max 0.2 m"),
    ("scaled pose", _set(["crate", "pose"], _pose(1.1 * np.eye(3), [0.3, -0.45, 0.01])),
     "crate.pose: is not a rigid transform (rotation must be orthonormal with det +1, last row 0 0 0 1)"),
    ("mirrored pose", _set(["crate", "pose"], _pose(np.diag([1.0, -1.0, 1.0]), [0.3, -0.45, 0.01])),
     "crate.pose: is not a rigid transform (rotation must be orthonormal with det +1, last row 0 0 0 1)"),
    ("3x4 pose", _set(["crate", "pose"], _pose(np.eye(3), [0.3, -0.45, 0.01])[:3]),
     "crate.pose: must be a 4x4 matrix, got 3 rows of [4] values"),
    ("crate on its side", _set(["crate", "pose"], _pose(np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]),
                                                        [0.3, -0.45, 0.2])),
     "crate.pose: the crate's z axis must point up (world +z; it may only turn about the vertical), "
     "got (0, -1, 0)"),
    ("NaN pose", _set(["crate", "pose"], [[1, 0, 0, float("nan")], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
     "crate.pose[0][3]: must be finite, got nan"),
    ("bad camera", _set(["T_base_camera"], _pose(2 * np.eye(3), [0, 0, 1])),
     "T_base_camera: is not a rigid transform (rotation must be orthonormal with det +1, last row 0 0 0 1)"),
    ("string size", _set(["crate", "wall_thickness"], "0.01"),
     "crate.wall_thickness: must be a number, got '0.01'"),
    ("unknown key", _set(["place", "colour"], "red"), "place.colour: unknown key"),
    ("unknown top-level key", _set(["crates"], 1), "crates: unknown key"),
    ("empty robot", _set(["robot"], ""), "robot: string should have at least 1 character, got ''"),
]


@pytest.mark.parametrize("mod, problem", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_validation_errors(mod, problem):
    d = copy.deepcopy(load_cell("fr3_bed").to_dict())
    mod(d)
    with pytest.raises(InputError) as e:
        WorkCell.from_dict(d, "cell.yaml")
    assert str(e.value) == f"cell.yaml: {problem}"
    assert "\n" not in str(e.value)


def test_missing_crate_and_assignment_checked():
    with pytest.raises(InputError, match=r"^work cell: crate: missing \(required\)$"):
        WorkCell()
    cell = load_cell("fr3_bed")
    with pytest.raises(InputError, match=r"^place policy: release_height: must be greater than 0, got -1.0$"):
        cell.place.release_height = -1.0


def test_cell_file_errors(tmp_path):
    good = (cells_dir() / "fr3_bed.yaml").read_text(encoding="utf-8")
    p = tmp_path / "extra.yaml"
    p.write_text(good + "lights: on\n", encoding="utf-8")
    with pytest.raises(InputError) as e:
        load_cell(p)
    assert str(e.value) == f"{p}: lights: unknown key"
    p = tmp_path / "latin1.yaml"
    p.write_bytes("# tuned by Andr\u00e9\n".encode("latin-1") + good.encode("utf-8"))
    with pytest.raises(InputError) as e:
        load_cell(p)
    assert str(e.value) == f"{p}: not UTF-8 text (byte 0xe9 at line 1, offset 15); save the work cell file as UTF-8"
    p = tmp_path / "list.yaml"
    p.write_text("- 1\n- 2\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"list.yaml: the document: must be a mapping, got list$"):
        load_cell(p)
    with pytest.raises(InputError, match="missing.yaml"):
        load_cell(tmp_path / "missing.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("crate: [\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"bad.yaml: invalid YAML"):
        load_cell(p)


def test_robot_path_relative_to_the_cell(tmp_path):
    import shutil

    from sp_motion.robot import robots_dir

    d = load_cell("fr3_bed").to_dict()
    # a robot YAML beside the cell file, named by a relative path
    shutil.copy(robots_dir() / "fr3.yaml", tmp_path / "my_arm.yaml")
    d["robot"] = "my_arm.yaml"
    cell = WorkCell.from_dict(d, tmp_path / "cell.yaml")
    robot = cell.load_robot()
    assert robot.yaml_path == (tmp_path / "my_arm.yaml").resolve()


def test_unknown_robot_in_a_cell_is_refused(tmp_path):
    d = load_cell("fr3_bed").to_dict()
    d["robot"] = "kuka"
    with pytest.raises(InputError, match=r"^kuka.yaml: robot: unknown robot 'kuka'; available: fr3, panda, ur5"):
        WorkCell.from_dict(d, "kuka.yaml")
