"""``sare data``: generate fractured datasets, scramble a fracture, convert folders to HDF5.

    sare data generate --out DIR --objects N --pieces A-B --fractures F --seed S [--format bb|hdf5]
    sare data generate --out DIR --mesh PATH... [--val-fraction 1]   (your own meshes; category = folder)
    sare data scramble FRACTURE_DIR --out DIR --seed S [--no-rotation] [--force] [--gt-out PATH]
    sare data convert BB_ROOT --out FILE.hdf5 [--layout rpf|garf] [--subset everyday]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from sare.cli.argtypes import fraction, non_negative_float, positive_int, seed
from sare.data.shapes import ALL_FAMILIES, FAMILIES
from sare.errors import SareError
from sare.paths import check_out_dir, check_out_file
from sare.progress import PROGRESS_SECONDS
from sare.value_ranges import folder_name_problem, parse_pieces


def _pieces(text: str) -> tuple[int, int]:
    try:
        return parse_pieces(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{exc}, got '{text}'") from None


def _folder_name(text: str) -> str:
    problem = folder_name_problem(text)
    if problem:
        raise argparse.ArgumentTypeError(f"{problem}, got '{text}'")
    return text


def _generate(args: argparse.Namespace) -> int:
    from sare.data.formats import write_rpf_hdf5
    from sare.data.generate import generate_dataset
    from sare.locking import hold

    if (args.objects is None) == (not args.mesh):
        raise SareError("sare data generate: give either --objects N (procedural shapes) or --mesh PATH... (your meshes)")
    fracturer = {"name": args.fracturer, **({"roughness": args.roughness} if args.roughness is not None else {}),
                 **({"max_pieces": args.max_pieces} if args.max_pieces is not None else {})}
    out = check_out_dir(args.out, "--out")
    args.plugins.registry.build("fracturer", fracturer, key="--fracturer")  # a bad name or parameter: before any write
    with hold(out, "data root"):  # one writer per root: a second run waits, then resumes (skips what exists)
        summary = generate_dataset(
            out,
            objects=args.objects,
            pieces=args.pieces,
            fractures=args.fractures,
            seed=args.seed,
            subset=args.subset,
            fracturer=fracturer,
            val_fraction=args.val_fraction,
            progress=not args.quiet,
            progress_seconds=args.progress_seconds,
            registry=args.plugins.registry,
            meshes=args.mesh,
            shapes={"families": args.families, "stretch": args.stretch, "random_up": args.random_up},
        )
    for note in summary.repaired:
        print(f"repaired {note}")
    for reason in summary.refused:
        print(f"refused {reason}")
    print(
        f"{args.out}: {summary.objects} objects ({summary.train} train / {summary.val} val), "
        f"{summary.fractures_written} fractures written, {summary.fractures_skipped} already present"
    )
    if args.format == "hdf5":
        out_file = Path(args.out) / f"{args.subset}.hdf5"
        with hold(out, "data root"):
            count = write_rpf_hdf5(args.out, out_file, subset=args.subset)
        print(f"{out_file}: {count} fractures (RPF layout)")
    return 0


def _scramble(args: argparse.Namespace) -> int:
    from sare.data.scramble import GT_FILE, scramble_fracture

    poses = scramble_fracture(args.fracture_dir, args.out, seed=args.seed, rotate=not args.no_rotation, force=args.force, gt_out=args.gt_out)
    print(f"{args.out}: {len(poses)} scrambled pieces; ground truth: {args.gt_out or Path(args.out) / GT_FILE}")
    return 0


def _convert(args: argparse.Namespace) -> int:
    from sare.data.formats import write_garf_hdf5, write_rpf_hdf5

    if not Path(args.bb_root).is_dir():
        raise SareError(f"Breaking Bad root not found: {args.bb_root}")
    check_out_file(args.out, "--out")
    writer = write_rpf_hdf5 if args.layout == "rpf" else write_garf_hdf5
    count = writer(args.bb_root, args.out, subset=args.subset)
    print(f"{args.out}: {count} fractures ({args.layout} layout)")
    return 0


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("data", help="generate, scramble and convert fracture datasets")
    sub = p.add_subparsers(dest="data_command", metavar="ACTION", required=True)

    g = sub.add_parser("generate", help="procedural objects fractured into Breaking Bad folders")
    g.add_argument("--out", required=True, help="dataset root to write (resumes if it exists)")
    g.add_argument("--objects", type=positive_int, default=None, help="number of procedural objects")
    g.add_argument("--mesh", nargs="+", metavar="PATH", help="fracture these OBJ/PLY/STL/GLB files or folders instead (repaired if not watertight; "
                   "category = folder name; the normalised mesh is saved as original.obj beside its fractures)")
    g.add_argument("--pieces", type=_pieces, default=(2, 20), help="pieces per fracture, A-B (default 2-20)")
    g.add_argument("--fractures", type=positive_int, default=1, help="fractures per object (default 1)")
    g.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    g.add_argument("--subset", type=_folder_name, default="everyday", help="subset folder name (default everyday)")
    g.add_argument("--format", choices=("bb", "hdf5"), default="bb", help="hdf5 also writes DIR/<subset>.hdf5 (RPF layout)")
    g.add_argument("--families", default="classic", help=f"shape families: classic (default: {', '.join(FAMILIES)}), all "
                   f"(adds {', '.join(ALL_FAMILIES[len(FAMILIES):])}) or a comma list")
    g.add_argument("--stretch", type=non_negative_float, default=0.0, help="random non-uniform scaling: per-axis log-scale in [-S, S] (default 0)")
    g.add_argument("--random-up", action="store_true", help="turn each object by a random rotation (its up axis points anywhere)")
    g.add_argument("--fracturer", default="voronoi", help="registered fracturer: voronoi (default, smooth bends), rough (faceted, "
                   "jagged), planar; see `sare plugins`")
    g.add_argument("--roughness", type=non_negative_float, default=None, help="fracture surface roughness (voronoi; 0 = planar)")
    g.add_argument("--max-pieces", type=positive_int, default=None, help="the fracturer's largest K (voronoi, rough: default 64)")
    g.add_argument("--val-fraction", type=fraction, default=0.2, help="fraction of objects in val (default 0.2)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.add_argument("--progress-seconds", type=non_negative_float, default=PROGRESS_SECONDS,
                   help=f"without a terminal: a progress line this often (default {PROGRESS_SECONDS:g})")
    g.set_defaults(func=_generate)

    s = sub.add_parser("scramble", help="write a fracture's pieces under random poses + gt_poses.json")
    s.add_argument("fracture_dir", help="a fracture folder, e.g. DIR/everyday/Vase/vase_000/fractured_0")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    s.add_argument("--force", action="store_true", help="replace what --out holds (by default a non-empty --out is refused)")
    s.add_argument("--gt-out", default=None, metavar="PATH", help="write the ground-truth poses to PATH instead of OUT/gt_poses.json "
                   "(a benchmark instance whose folder holds only the pieces)")
    s.add_argument("--no-rotation", action="store_true", help="only move the pieces (keep their orientation), as the CPU quickstart is trained")
    s.set_defaults(func=_scramble)

    c = sub.add_parser("convert", help="convert a Breaking Bad folder into an HDF5 file")
    c.add_argument("bb_root", help="Breaking Bad root (with data_split/)")
    c.add_argument("--out", required=True, help="output .hdf5 file")
    c.add_argument("--layout", choices=("rpf", "garf"), default="rpf", help="HDF5 layout (default rpf)")
    c.add_argument("--subset", default="everyday", help="subset (default everyday)")
    c.set_defaults(func=_convert)
