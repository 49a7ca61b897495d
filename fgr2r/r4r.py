"""``python -m fgr2r.r4r --split val_unseen [--fine-grained [--rule paper|proposed] [--speaker CKPT]]``:
write R4R (or fine-grained R4R) from an R2R (FGR2R) split.

The default outputs are ``<data root>/R4R/R4R_<split>.json`` and, with ``--fine-grained``,
``<data root>/FGR4R/FGR4R_<split>.json`` (paper rule) or ``FGR4R_<split>_proposed.json``, where the
loaders and ``python -m fgr2r.score --dataset r4r`` look for them. ``--fine-grained`` reads
``FGR2R/FGR2R_<split>.json`` or ``--fgr2r-file`` (e.g. the generated train file of
``python -m fgr2r.align --make-train``) and prints the split's counts (``--stats-json``: also as
one JSON object on the last line). The rules: :mod:`fgr2r.data.fgr4r`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from fgr2r.atomic import checked_target
from fgr2r.data.episodes import parse_items, read_items, split_file
from fgr2r.data.graph import NavGraph
from fgr2r.data.r4r import R4R_DISTANCE_THRESHOLD, generate_r4r, r4r_settings, write_r4r
from fgr2r.errors import ArgumentParser, DataError, number, run_command
from fgr2r.paths import data_root, file_sha256


def release_splits(data_dir: str | None) -> list[Path]:
    """The R2R and FGR2R split files of the data root (``R2R/R2R_*.json``, ``FGR2R/FGR2R_*.json``)."""
    root = data_root(data_dir)
    return sorted(p for folder in ("R2R", "FGR2R") for p in (root / folder).glob(f"{folder}_*.json"))


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.r4r", description=__doc__.split("\n\n")[0])
    parser.add_argument("--split", required=True, help="R2R split: train, val_seen or val_unseen")
    parser.add_argument("--data-dir", default=None, help="data root (default: $FGR2R_DATA or data/)")
    parser.add_argument("-o", "--output", default=None, help="output file (default: under the data root, see above)")
    parser.add_argument("--distance-threshold", type=number(minimum=0), default=R4R_DISTANCE_THRESHOLD,
                        help="join when the connector is at most this long, metres (default 3.0)")
    parser.add_argument("--fine-grained", action="store_true", help="write FGR4R from an FGR2R-format split")
    parser.add_argument("--rule", choices=("paper", "proposed"), default="paper",
                        help="who describes the connector: the second's first sub-instruction (paper) or its own "
                             "sub-instruction, the first's final stopping one dropped (proposed)")
    parser.add_argument("--speaker", default=None,
                        help="proposed rule: a speaker checkpoint writes the connector sub-instructions "
                             "(default: a description of the connector's turn and length)")
    parser.add_argument("--fgr2r-file", default=None, help="FGR2R-format input (default: <data root>/FGR2R/FGR2R_<split>.json)")
    parser.add_argument("--device", default="cpu", help="the speaker's device (cpu | cuda | auto)")
    parser.add_argument("--stats-json", action="store_true", help="with --fine-grained: the counts as JSON, last line")
    args = parser.parse_args(argv)

    def run() -> None:
        if args.speaker and not (args.fine_grained and args.rule == "proposed"):
            raise ValueError("--speaker writes connector sub-instructions: it needs --fine-grained --rule proposed")
        src = args.fgr2r_file or split_file("fgr2r" if args.fine_grained else "r2r", args.split, args.data_dir)
        # never over what it reads, nor over a released split that loaders would read as R2R/FGR2R
        inputs = [src, args.speaker, *release_splits(args.data_dir)]
        if args.fine_grained:
            from fgr2r.data.fgr4r import fgr4r_file

            out = checked_target(args.output or fgr4r_file(args.split, args.rule, args.data_dir), inputs)
        else:
            out = checked_target(args.output or split_file("r4r", args.split, args.data_dir), inputs)
        items = read_items(src)
        if not items:
            raise DataError("holds no items (an empty list): there are no paths to join", file=str(src))
        scans = sorted({item["scan"] for item in items if isinstance(item, dict) and "scan" in item})
        graph = NavGraph.load(args.data_dir, scans)
        if args.fine_grained:
            from fgr2r.data.fgr4r import generate_fgr4r

            describe = None
            if args.speaker:
                from fgr2r.devices import resolve_device
                from fgr2r.run.speaker_io import speaker_describer

                describe = speaker_describer(args.speaker, args.data_dir, resolve_device(args.device))
            joined, stats = generate_fgr4r(items, graph, args.rule, describe, args.distance_threshold, str(src))
            out = write_r4r(joined, out, r4r_settings(args.distance_threshold, True, args.rule,
                                                      file_sha256(args.speaker) if args.speaker else None))
            print(f"wrote {out}")
            print(stats.summary())
            if args.stats_json:
                print(json.dumps(stats.as_dict()))
            return
        parse_items(items, str(src), graph)  # validates every field before joining
        partial = next((it for it in items if len(it["path"]) < 2 or "distance" not in it), None)
        if partial is not None:  # the test split: each episode's start only, its route withheld
            raise DataError(f"split {args.split} has no paths to join (only start viewpoints); R4R is "
                            "built from train, val_seen or val_unseen", file=str(src),
                            item=str(partial.get("path_id")), field="path")
        joined = generate_r4r(items, graph, args.distance_threshold)
        write_r4r(joined, out, r4r_settings(args.distance_threshold))
        print(f"wrote {len(joined)} R4R paths ({9 * len(joined)} instructions) from {len(items)} R2R paths to {out}")

    return run_command(run, ValueError)


if __name__ == "__main__":
    sys.exit(main())
