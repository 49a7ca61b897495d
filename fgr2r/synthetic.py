"""``python -m fgr2r.synthetic``: write a synthetic data root (see :mod:`fgr2r.data.synthetic`).

    python -m fgr2r.synthetic --out DIR [--seed N]     # anywhere
    python -m fgr2r.synthetic [--seed N]               # into the cache, as training would

It prints the world's statistics and, last, the data root, so
``export FGR2R_DATA=$(python -m fgr2r.synthetic --quiet)`` points everything at it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import fields

from fgr2r.data.synthetic import WorldSizes, generate_world, synthetic_data_root
from fgr2r.errors import ArgumentParser, count, run_command

_OPTIONS = {  # command-line flag -> WorldSizes field
    "--train-houses": "num_train_houses",
    "--unseen-houses": "num_unseen_houses",
    "--train-paths": "train_paths_per_house",
    "--val-seen-paths": "val_seen_paths_per_house",
    "--val-unseen-paths": "val_unseen_paths_per_house",
    "--instructions-per-path": "instructions_per_path",
}


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m fgr2r.synthetic",
                                description="Write a synthetic fgr2r data root in the real file formats.")
    p.add_argument("--out", default=None,
                   help="directory to write (default: the cache, $FGR2R_CACHE or ~/.cache/fgr2r, under synthetic/)")
    p.add_argument("--seed", type=count(0), default=0, help="world seed (default 0)")
    defaults = WorldSizes()
    help_of = {f.name: f.name.replace("_", " ") for f in fields(WorldSizes)}
    for flag, name in _OPTIONS.items():
        p.add_argument(flag, type=count(1), default=getattr(defaults, name), dest=name,
                       help=f"{help_of[name]} (default {getattr(defaults, name)})")
    p.add_argument("--force", action="store_true", help="write over a non-empty --out")
    p.add_argument("--quiet", action="store_true", help="print only the data root")
    return p


def format_statistics(world: dict) -> str:
    """The split table of a ``world.json``."""
    cols = [("houses", "houses", "d"), ("paths", "paths", "d"), ("instructions", "instr", "d"),
            ("stairs_paths", "stairs", "d"), ("mean_path_length_m", "len m", ".2f"),
            ("viewpoints_per_sub_instruction", "vp/sub", ".2f"), ("single_viewpoint_share", "single", ".2f"),
            ("sub_instructions_per_instruction", "sub/instr", ".2f")]
    lines = ["split       " + "".join(f"{head:>10}" for _, head, _ in cols)]
    for split, st in world["statistics"].items():
        lines.append(f"{split:<12}" + "".join(f"{st.get(key, 0):>10{fmt}}" for key, _, fmt in cols))
    vps = [h["viewpoints"] for h in world["houses"]]
    lines.append(f"{len(vps)} houses, {min(vps)}-{max(vps)} viewpoints each ({sum(vps)} in all)")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    sizes = {name: getattr(args, name) for name in _OPTIONS.values()}
    t0 = time.perf_counter()

    def run() -> None:
        if args.out is None:
            root = synthetic_data_root(args.seed, **sizes)
        else:
            root = generate_world(args.out, args.seed, overwrite=args.force, **sizes)
        if not args.quiet:
            world = json.loads((root / "world.json").read_text())
            print(format_statistics(world))
            print(f"seed {args.seed}, generator version {world['version']}, {time.perf_counter() - t0:.1f}s")
        print(root)

    return run_command(run, FileExistsError, TypeError, ValueError)

if __name__ == "__main__":
    sys.exit(main())
