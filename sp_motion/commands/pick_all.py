"""`sp-motion pick-all`: one RGB-D frame -> every tuber picked and placed in the cell's crate.

Thin layer over the library: :func:`sp_motion.pipeline.perceive` (the shipped saliency model,
or ``--mask``), :func:`sp_motion.sequence.plan_sequence` in the work cell, then
``DIR/grasps.json``, ``DIR/sequence.json`` (``sp_motion.sequence/1``), ``DIR/sequence.csv`` and,
when the viewer is available, ``DIR/sequence.html``, written as one atomic group.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..errors import InputError

OUTPUTS = ("grasps.json", "sequence.json", "sequence.csv")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from perception.detect import METHODS

    from ..sequence import ORDER_STRATEGIES

    p.add_argument("--rgb", required=True, type=Path, help="RGB image (PNG/JPEG)")
    p.add_argument("--depth", required=True, type=Path,
                   help="aligned depth: 16-bit PNG (units of the camera's depth_scale) or .npy metres")
    p.add_argument("--camera", required=True, type=Path, help="camera YAML with T_base_camera (perception.Camera)")
    p.add_argument("--mask", type=Path, help="binary/probability mask PNG (default: the shipped segmentation model)")
    p.add_argument("--robot", default=None,
                   help="robot name (fr3, panda, ur5) or robot YAML (default: the cell's robot, else fr3)")
    p.add_argument("--cell", default=None,
                   help="work cell: bundled name (fr3_bed, panda_bed, ur5_bed) or cell YAML (default <robot>_bed)")
    p.add_argument("--order", choices=ORDER_STRATEGIES, default="top_first", help="picking order (default top_first)")
    # centroid alone rejects every strongly bent tuber (its centroid lies off it): on 50 generated
    # beds (benchmarks/sequence_planning.py) 11 rejected, 74 -> 77 of 103 graspable tubers planned
    p.add_argument("--method", choices=METHODS, default="centroid-thickest",
                   help="grasp pixel (perception.detect): centroid-thickest (default: the centroid, or the "
                        "thickest cross-section where a bent tuber's centroid is off it), centroid (seed 000; "
                        "rejects bent tubers), nearest-contour, auto, thickest")
    p.add_argument("--config", default=None, help="plan config YAML (sp_motion.PlanConfig fields)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--no-html", action="store_true", help="skip the meshcat HTML replay (sequence.html)")


def html_exporter():
    """The viewer's ``export_sequence_html(seq, scene_or_None, path, files=None)``, or None when
    this build has no sequence viewer."""
    try:
        from ..viz import export_sequence_html
    except ImportError:
        return None
    return export_sequence_html


def output_names(html: bool) -> list[str]:
    return list(OUTPUTS) + (["sequence.html"] if html else [])


def check_outputs(out: Path, names) -> None:
    """Refuse, before anything is computed, an output folder that cannot take the files."""
    from ..fileio import check_output_path

    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; give a folder for the sequence files")
    for name in names:
        check_output_path(out / name, "--out", create_parents=True)


def write_outputs(out: Path, result, seq, *, scene=None, extra: dict | None = None, html: bool = True,
                  html_kw: dict | None = None) -> list[Path]:
    """grasps.json, sequence.json, sequence.csv (and sequence.html when the viewer exists and
    ``html``; ``html_kw`` go to it) in ``out`` as one atomic group: all replace their old
    versions, or none does."""
    from ..fileio import atomic_files, ensure_parent
    from ..sequence_io import sequence_csv_text, sequence_json_text

    doc = result.to_dict()
    doc.update(extra or {})
    doc["picks"] = [{"grasp": p.tuber, "status": p.status, "reason": p.reason} for p in seq.picks]
    texts = {"grasps.json": json.dumps(doc, indent=2) + "\n", "sequence.json": sequence_json_text(seq),
             "sequence.csv": sequence_csv_text(seq)}
    export = html_exporter() if html else None
    ensure_parent(out / "sequence.json")
    written = []
    with atomic_files() as files:
        for name, text in texts.items():
            written.append(files.write(out / name, text))
        if export is not None:
            written.append(Path(export(seq, scene, out / "sequence.html", files=files, **(html_kw or {}))))
    return written


def run(args: argparse.Namespace) -> int:
    import cv2

    from perception.camera import Camera
    from perception.commands.detect import read_depth, read_image, read_mask
    from perception.deproject import depth_to_metres
    from perception.errors import CameraError

    from ..cell import load_cell
    from ..pipeline import perceive
    from ..plan import PlanConfig
    from ..robot import load_robot
    from ..sequence import SequenceConfig, plan_sequence

    out: Path = args.out
    html = not args.no_html and html_exporter() is not None
    names = output_names(html)
    check_outputs(out, names)
    # inputs first, cheapest first: nothing is detected or planned before they are all good
    plan_config = PlanConfig.from_yaml(args.config) if args.config else None  # None: the sequence defaults
    if args.cell is not None:
        cell = load_cell(args.cell)
        robot = load_robot(args.robot) if args.robot else cell.load_robot()
    else:
        robot = load_robot(args.robot or "fr3")
        cell = load_cell(f"{robot.name}_bed")
    cell.check_reach(robot)  # a crate out of reach: one line naming the cell file
    camera = Camera.from_yaml(args.camera)
    if not camera.has_extrinsics:
        raise CameraError(f"{args.camera}: the camera has no T_base_camera, so its grasps are camera-frame "
                          "only and cannot be planned; add T_base_camera (4x4, base <- camera)")
    rgb = cv2.cvtColor(read_image(args.rgb, "RGB", cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    depth = read_depth(args.depth)
    mask = None if args.mask is None else read_mask(args.mask)

    result = perceive(rgb, depth, camera, mask=mask, method=args.method)
    if not result.detections:
        why = "".join(f"; at pixel ({d.pixel[0]:.0f}, {d.pixel[1]:.0f}): {d.reason}" for d in result.rejected[:3])
        raise InputError(f"{args.rgb}: no graspable tuber detected ({len(result.rejected)} rejected{why})")
    seq = plan_sequence(robot, result, cell, depth=depth_to_metres(depth, camera),
                        config=SequenceConfig(order=args.order), plan_config=plan_config)
    print(f"{len(result.detections)} tuber(s) detected, {len(result.rejected)} rejected; robot {robot.name}, "
          f"cell {cell.source}, order {args.order}")
    print(seq.summary())
    written = write_outputs(out, result, seq, extra={"cell": cell.source, "order": args.order},
                            html=html)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0
