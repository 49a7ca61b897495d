"""``python -m fgr2r.r4r --split val_unseen [--data-dir DIR] [-o OUT]``: write R4R from an R2R split.

The default output is ``<data root>/R4R/R4R_<split>.json``, where the loaders and
``python -m fgr2r.score --dataset r4r`` look for it.
"""

from __future__ import annotations

import sys

from fgr2r.atomic import checked_target
from fgr2r.data.episodes import parse_items, read_items, split_file
from fgr2r.data.graph import NavGraph
from fgr2r.data.r4r import R4R_DISTANCE_THRESHOLD, generate_r4r, write_r4r
from fgr2r.errors import ArgumentParser, DataError, number, run_command


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.r4r", description=__doc__.splitlines()[0])
    parser.add_argument("--split", required=True, help="R2R split: train, val_seen or val_unseen")
    parser.add_argument("--data-dir", default=None, help="data root (default: $FGR2R_DATA or data/)")
    parser.add_argument("-o", "--output", default=None, help="output file (default: <data root>/R4R/R4R_<split>.json)")
    parser.add_argument("--distance-threshold", type=number(minimum=0), default=R4R_DISTANCE_THRESHOLD,
                        help="join when the connector is at most this long, metres (default 3.0)")
    args = parser.parse_args(argv)

    def run() -> None:
        src = split_file("r2r", args.split, args.data_dir)
        out = checked_target(args.output or split_file("r4r", args.split, args.data_dir))  # fail before the work
        items = read_items(src)
        scans = sorted({item["scan"] for item in items if isinstance(item, dict) and "scan" in item})
        graph = NavGraph.load(args.data_dir, scans)
        parse_items(items, str(src), graph)  # validates every field before joining
        partial = next((it for it in items if len(it["path"]) < 2 or "distance" not in it), None)
        if partial is not None:  # the test split: each episode's start only, its route withheld
            raise DataError(f"split {args.split} has no paths to join (only start viewpoints); R4R is "
                            "built from train, val_seen or val_unseen", file=str(src),
                            item=str(partial.get("path_id")), field="path")
        joined = generate_r4r(items, graph, args.distance_threshold)
        write_r4r(joined, out)
        print(f"wrote {len(joined)} R4R paths ({9 * len(joined)} instructions) from {len(items)} R2R paths to {out}")

    return run_command(run)


if __name__ == "__main__":
    sys.exit(main())
