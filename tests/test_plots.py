"""plot_trajectory: one PNG per quantity, for a Trajectory and for a PlanFile."""

import numpy as np
import pytest

from sp_motion.errors import InputError
from sp_motion.export import PlanFile
from sp_motion.limits import JointLimits
from sp_motion.plots import plot_trajectory
from sp_motion.timing import time_path
from sp_motion.trajectory import Trajectory, hold

NQ = 4
LIM = JointLimits(np.full(NQ, -2.0), np.full(NQ, 2.0), np.full(NQ, 1.5), np.full(NQ, 6.0),
                  np.full(NQ, 1000.0))


def traj():
    q0, q1 = np.zeros(NQ), np.array([0.5, -0.5, 0.2, 0.1])
    return Trajectory.from_pieces([("transfer", time_path(np.array([q0, q1]), LIM)),
                                   ("grasp", hold(q1, 0.2)),
                                   ("lift", time_path(np.array([q1, q0]), LIM))])


def test_writes_three_pngs_of_the_data(tmp_path):
    import matplotlib.image as mpimg

    tr = traj()
    paths = plot_trajectory(tr, LIM, tmp_path / "plots")
    assert [p.name for p in paths] == ["joint_positions.png", "joint_velocities.png",
                                       "joint_accelerations.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = mpimg.imread(p)
        assert img.shape[0] > 200 and img.shape[1] > 500
        assert img[..., :3].std() > 0.05  # not a blank canvas
    # a different trajectory gives a different picture
    other = plot_trajectory(Trajectory.from_pieces([("hold", hold(np.zeros(NQ), 1.0))]), LIM,
                            tmp_path / "other")
    assert other[1].read_bytes() != paths[1].read_bytes()


def test_planfile_input_and_bad_limits(tmp_path):
    tr = traj()
    t, q, qd, qdd = tr.sample_uniform(1e-3)
    pf = PlanFile(robot="r", joint_names=list("abcd"), dt=1e-3, t=t, q=q, qd=qd, qdd=qdd,
                  segments=tr.segments, gripper=[], limits=LIM, tcp_frame="tcp", poses={})
    paths = plot_trajectory(pf, pf.limits, tmp_path, prefix="plan_")
    assert len(paths) == 3 and all(p.name.startswith("plan_") and p.stat().st_size > 1000
                                   for p in paths)
    with pytest.raises(InputError, match="joints"):
        plot_trajectory(tr, JointLimits(-np.ones(2), np.ones(2), np.ones(2), np.ones(2), np.ones(2)),
                        tmp_path)
