"""The exported HTML in a real browser: headless Chromium unpacks the gzipped meshcat commands,
renders the robot with WebGL and the ``?t=`` seek hook poses it at two different times
(screenshots, taken over the DevTools protocol, compared pixel by pixel)."""

from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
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
# Flags from the project notes: no sandbox (root in a container), no GPU (software WebGL),
# nothing that reaches for the network on these offline machines, a fresh profile per run.
# Not --enable-unsafe-swiftshader: with it the visual-mesh page stalled past 100 s here.
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars", f"--window-size={SIZE[0]},{SIZE[1]}"]
# The page's seek hook sets this title once the animation is loaded and posed (html.SEEK_SCRIPT).
POSED = "sp_motion pick at t="


class Chromium:
    """Headless Chromium driven over the DevTools protocol on a pipe (--remote-debugging-pipe:
    JSON messages separated by NUL on fds 3 and 4), so a screenshot is taken when the page says
    it is posed rather than after a guessed delay (--screenshot + --virtual-time-budget stalled
    now and then on the big visual-mesh page)."""

    def __init__(self, tmp: Path):
        to_child_r, self._w = os.pipe()
        self._r, from_child_w = os.pipe()
        # Park the child's ends above 10 so dup2 onto 3 and 4 cannot clobber one another;
        # close_fds=False because Popen would close 3 and 4 after preexec_fn (our own ends are
        # non-inheritable, so only these reach Chromium).
        hi_r, hi_w = fcntl.fcntl(to_child_r, fcntl.F_DUPFD, 10), fcntl.fcntl(from_child_w, fcntl.F_DUPFD, 10)

        def fds():
            os.dup2(hi_r, 3)
            os.dup2(hi_w, 4)

        self.proc = subprocess.Popen(
            [CHROMIUM, *FLAGS, f"--user-data-dir={tempfile.mkdtemp(dir=tmp)}", "--remote-debugging-pipe",
             "about:blank"], close_fds=False, preexec_fn=fds, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL, start_new_session=True)
        for fd in (to_child_r, from_child_w, hi_r, hi_w):
            os.close(fd)
        self._buf = b""
        self._id = 0
        try:
            page = next(t for t in self.call("Target.getTargets")["targetInfos"] if t["type"] == "page")
            self.session = self.call("Target.attachToTarget", targetId=page["targetId"],
                                     flatten=True)["sessionId"]
            self.call("Emulation.setDeviceMetricsOverride", session=True, width=SIZE[0], height=SIZE[1],
                      deviceScaleFactor=1, mobile=False)
        except BaseException:
            self.close()
            raise

    def call(self, method: str, timeout: float = 60.0, session: bool = False, **params) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = self.session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply["result"]
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._r], [], [], left)[0]:
                raise TimeoutError(f"chromium did not answer {method} within {timeout:g} s")
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise RuntimeError(f"chromium exited (rc {self.proc.poll()}) during {method}")
            self._buf += chunk

    def screenshot(self, url: str, timeout: float = 90.0) -> np.ndarray:
        """Open ``url``, wait for the seek hook's title and two rendered frames, capture."""
        import cv2

        self.call("Page.navigate", session=True, url=url)
        deadline = time.monotonic() + timeout
        while True:
            title = self.call("Runtime.evaluate", session=True, expression="document.title",
                              returnByValue=True)["result"].get("value", "")
            if title.startswith(POSED):
                break
            if time.monotonic() > deadline:
                pytest.fail(f"{url}: not posed within {timeout:g} s (title {title!r})")
            time.sleep(0.2)
        self.call("Runtime.evaluate", session=True, awaitPromise=True, expression=(
            "new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(1))))"))
        png = base64.b64decode(self.call("Page.captureScreenshot", session=True, format="png")["data"])
        img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[:2] == (SIZE[1], SIZE[0]), getattr(img, "shape", None)
        return img.astype(np.int16)

    def close(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(10)
        os.close(self._w)
        os.close(self._r)


def _url(html: Path, t: float) -> str:
    return html.resolve().as_uri() + f"?t={t}"


def _screenshots(urls: list[str], tmp: Path) -> list[np.ndarray]:
    browser = Chromium(tmp)
    try:
        return [browser.screenshot(u) for u in urls]
    finally:
        browser.close()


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


@pytest.mark.slow
def test_visual_meshes_page_renders_and_moves(html, tmp_path):
    """The demo's default: the robot's COLLADA visual meshes (~10 MB gzipped in the page)."""
    from sp_motion.viz import export_html

    _, _, plan = html
    page = export_html(plan, None, tmp_path / "visual.html", geometry="visual", fps=10)
    start, end = _screenshots([_url(page, 0.0), _url(page, plan.duration)], tmp_path)
    assert start.std() > 15 and len(np.unique(start.reshape(-1, 3), axis=0)) > 200
    moved = (np.abs(start - end).sum(axis=2) > 40).mean()
    assert moved > 0.01, f"only {moved:.2%} of the pixels changed between t=0 and the end"
