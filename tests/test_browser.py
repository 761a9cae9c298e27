"""The exported HTML in a real browser: headless Chromium unpacks the gzipped meshcat commands,
renders the robot with WebGL and the ``?t=`` seek hook poses it at two different times
(screenshots compared pixel by pixel)."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from sp_motion import Grasp, load_robot, plan_pick
from sp_motion.viz import PickViewer, Scene, Tuber

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed "
                                 "(Debian package 'chromium'; .ci/run installs it)")]
SIZE = (640, 480)
# Flags from the project notes: no sandbox (root in a container), no GPU (SwiftShader WebGL),
# nothing that reaches for the network on these offline machines, a fresh profile per run.
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader",  # software WebGL: opt in (the silent fallback is deprecated)
         "--hide-scrollbars", f"--window-size={SIZE[0]},{SIZE[1]}", "--virtual-time-budget=6000"]


def _start_screenshot(url: str, png: Path, profile: Path) -> subprocess.Popen:
    return subprocess.Popen([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={png}", url],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _url(html: Path, t: float) -> str:
    return html.resolve().as_uri() + f"?t={t}"


def _screenshots(urls: list[str], tmp: Path) -> list[np.ndarray]:
    import cv2

    procs = []
    for i, url in enumerate(urls):  # in parallel: each Chromium takes a few seconds
        png = tmp / f"shot{i}.png"
        procs.append((png, _start_screenshot(url, png, Path(tempfile.mkdtemp(dir=tmp)))))
    images = []
    for png, p in procs:
        try:
            _, err = p.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            pytest.fail("chromium did not finish the screenshot within 120 s")
        assert png.is_file(), f"chromium wrote no screenshot (rc {p.returncode}): {err.decode()[-500:]}"
        img = cv2.imread(str(png))
        assert img is not None and img.shape[:2] == (SIZE[1], SIZE[0])
        images.append(img.astype(np.int16))
    return images


@pytest.fixture(scope="module")
def html(tmp_path_factory):
    robot = load_robot("fr3")
    plan = plan_pick(robot, Grasp([0.5, 0.05, 0.03], [0.0, 1.0, 0.0], width=0.05))
    path = tmp_path_factory.mktemp("html") / "plan.html"
    # Collision meshes keep the file small and the software WebGL quick.
    viewer = PickViewer(robot, geometry="collision")
    viewer.show_scene(Scene(tubers=[Tuber([0.5, 0.05, 0.015], [0, 1, 0], 0.15, 0.05, "tuber_1")]))
    viewer.show_plan(plan, fps=15)
    viewer.save_html(path)
    # A control page: the same scene, the robot hidden.
    control = path.with_name("no_robot.html")
    viewer.vis["robot"].set_property("visible", False)
    viewer.save_html(control)
    return path, control, plan


def test_chromium_draws_the_robot_and_it_moves_between_times(html, tmp_path):
    path, control, plan = html
    start, end, hidden = _screenshots([_url(path, 0.0), _url(path, plan.duration), _url(control, 0.0)],
                                      tmp_path)
    for img in (start, end):
        # Not blank: a rendered 3D scene, not one flat colour (failed WebGL gives a white page).
        assert img.std() > 15
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 200
    # The robot is drawn: hiding it changes a sizeable part of the picture.
    robot_px = (np.abs(start - hidden).sum(axis=2) > 40).mean()
    assert robot_px > 0.02, f"only {robot_px:.2%} of the pixels show the robot"
    # The seek hook works: start (home posture) and end (after the lift) differ.
    moved = (np.abs(start - end).sum(axis=2) > 40).mean()
    assert moved > 0.01, f"only {moved:.2%} of the pixels changed between t=0 and the end"
