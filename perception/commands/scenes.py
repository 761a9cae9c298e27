"""`sp-motion scenes generate`: procedural RGB-D sweet-potato scenes with ground truth."""

from __future__ import annotations

import argparse

from sp_motion.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    g = sub.add_parser("generate", help="render N scenes into a folder (rgb/ depth/ mask/ instance/ camera/ gt/)")
    g.add_argument("--n", type=int, default=500, help="number of scenes (default 500)")
    g.add_argument("--seed", type=int, default=0, help="data set seed; scene i uses [seed, i] (default 0)")
    g.add_argument("--out", required=True, help="output folder")
    g.add_argument("--width", type=int, default=640)
    g.add_argument("--height", type=int, default=480)
    g.add_argument("--start", type=int, default=0, help="index of the first scene (to split a run)")
    g.add_argument("--labelme", action="store_true", help="also write Labelme JSON polygons (labelme/)")
    g.add_argument("--meshes", action="store_true", help="also write tuber OBJ meshes in the base frame (mesh/)")
    g.add_argument("--clean-depth", action="store_true", help="also write the noise-free depth (depth_clean/, mm)")
    g.add_argument("--workers", type=int, default=1,
                   help="render scenes as Ray tasks on a local Ray with this many CPUs (default 1: in-process)")
    g.add_argument("--ray-address", default=None,
                   help="render on an existing Ray cluster (host:port, ray://host:port or auto) instead")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    if getattr(args, "action", None) != "generate":
        raise InputError("missing action: use `sp-motion scenes generate --n N --seed S --out DIR`")
    if args.n < 1:
        raise InputError(f"--n must be >= 1, got {args.n}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    if args.start < 0:
        raise InputError(f"--start must be >= 0, got {args.start}")
    if not (32 <= args.width <= 4096 and 32 <= args.height <= 4096):
        raise InputError(f"--width/--height {args.width}x{args.height} out of range (32..4096)")
    if args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    if args.ray_address is not None:
        if args.workers != 1:
            raise InputError("--workers and --ray-address: give one (the cluster's CPUs run the tasks)")
        from sp_motion.sim.trials import check_ray_address

        check_ray_address(args.ray_address)
    from perception.scenes import generate_dataset

    stems = generate_dataset(args.out, args.n, seed=args.seed, width=args.width, height=args.height,
                             labelme=args.labelme, meshes=args.meshes, progress=not args.no_progress,
                             start=args.start, clean_depth=args.clean_depth, workers=args.workers,
                             ray_address=args.ray_address)
    print(f"wrote {len(stems)} scenes to {args.out}")
    return 0
