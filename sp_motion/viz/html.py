"""Self-contained HTML of a pick: meshcat's ``static_html()`` plus a seek hook and a caption.

The file embeds meshcat's viewer (three.js) and every mesh, so it opens from disk with no
server or network. Opened plainly it replays the animation; ``plan.html?t=1.25`` (or
``#t=1.25``) pauses the animation at t = 1.25 s instead, which a test or a report screenshot
uses to look at one instant.
"""

from __future__ import annotations

import html as _html
from pathlib import Path

from ..errors import VisualizationError

# Runs after meshcat's own <script>; its commands are async fetch() calls, so wait until the
# animation is loaded before seeking. document.title reports the state for browser tests.
SEEK_SCRIPT = """
<script>
(function () {
  var q = new URLSearchParams(window.location.search);
  var h = new URLSearchParams(window.location.hash.replace(/^#/, ""));
  var t = q.has("t") ? q.get("t") : h.get("t");
  if (t === null || t === "") { return; }
  t = parseFloat(t);
  var tries = 0;
  function seek() {
    var a = (typeof viewer !== "undefined") ? viewer.animator : null;
    if (a && a.actions && a.actions.length > 0) {
      a.pause();
      a.seek(t);
      a.display_progress(t);
      document.title = "sp_motion pick at t=" + t;
    } else if (tries++ < 400) {
      setTimeout(seek, 25);
    }
  }
  seek();
})();
</script>
"""

CAPTION_STYLE = ("position:fixed;left:8px;bottom:8px;max-width:60vw;padding:6px 9px;"
                 "background:rgba(255,255,255,0.85);font:12px/1.35 sans-serif;color:#222;"
                 "border-radius:4px;pointer-events:none;white-space:pre-line;z-index:10")


TARGET_SCRIPT = """
<script>
(function () {{
  // Orbit target in the camera's y-up frame (world x, z, -y), as meshcat's controls expect.
  viewer.controls.target.set({x:.6g}, {z:.6g}, {my:.6g});
  viewer.controls.update();
  viewer.set_dirty();
}})();
</script>
"""


def finish_html(page: str, caption: str | None = None, target=None) -> str:
    """meshcat's static page + the seek hook (+ an orbit ``target`` in the base frame and a
    plain-text caption overlay, both optional)."""
    if "</body>" not in page:
        raise VisualizationError("meshcat's static HTML has no </body>; cannot add the seek hook")
    extra = SEEK_SCRIPT
    if target is not None:
        x, y, z = (float(v) for v in target)
        extra += TARGET_SCRIPT.format(x=x, z=z, my=-y)
    if caption:
        extra += f'<div id="sp-motion-caption" style="{CAPTION_STYLE}">{_html.escape(caption)}</div>\n'
    i = page.rindex("</body>")
    return page[:i] + extra + page[i:]


def export_html(plan, scene=None, path: str | Path = "plan.html", *, robot=None,
                geometry: str = "visual", fps: float = 30.0, point_stride: int = 4,
                caption: str | None = None) -> Path:
    """Write a self-contained HTML replaying ``plan`` in ``scene``; returns the path.

    Args:
        plan: a :class:`sp_motion.PickPlan` (or any object with ``trajectory``, ``segments``,
            ``gripper``, ``poses``, ``candidates``; a ``PlanFile`` from ``read_plan_json`` works
            with ``robot`` given).
        scene: a :class:`sp_motion.viz.Scene` or None (robot and plan only).
        robot: the robot (default ``plan.robot``); a name or a ``Robot``.
        geometry: "visual" meshes (true look, larger file) or "collision" (coarse, small).
        fps: keyframes per second of the animation.
        caption: text shown in a corner (default: the plan's summary line).
    """
    from .viewer import PickViewer

    robot = robot if robot is not None else getattr(plan, "robot", None)
    if robot is None:
        raise VisualizationError("export_html needs the robot: pass robot= for a plan read from JSON")
    viewer = PickViewer(robot, geometry=geometry)
    if scene is not None:
        viewer.show_scene(scene, point_stride=point_stride)
    viewer.show_plan(plan, fps=fps)
    if caption is None:
        caption = viewer.caption(plan)
    return viewer.save_html(path, caption=caption)
