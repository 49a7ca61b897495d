"""Command line of the sub-path aligner (:mod:`fgr2r.data.aligner`).

    python -m fgr2r.align IN.json -o OUT.json [--data-dir DIR] [--decode marginal|viterbi]
    python -m fgr2r.align --make-train [--data-dir DIR] [--parser spacy] [--force]

The first form reads FGR2R-format items (``scan``, ``path``, ``new_instructions``; ``heading``
optional, any other keys kept) and writes them back with ``chunk_view`` (per instruction, 1-based
``[start, end]`` pairs into ``path``). The second writes the generated train file (chunker
sub-instructions over ``R2R/R2R_train.json``, aligner sub-paths) into the cache directory, where
:func:`fgr2r.data.aligner.training_fgr2r_file` finds it. Bad input exits 1 with a message naming
the file, the item and the field.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence

from fgr2r.atomic import checked_target, write_json
from fgr2r.data.aligner import (
    SubPathAligner,
    make_generated_train,
)
from fgr2r.errors import ArgumentParser, DataError, run_command
from fgr2r.paths import data_root


def _scans_of(items: list, file: str) -> list[str]:
    scans = []
    for k, item in enumerate(items):
        if not isinstance(item, dict) or "scan" not in item:
            name = str(item.get("path_id", k)) if isinstance(item, dict) else str(k)
            raise DataError("missing key", file=file, item=name, field="scan")
        scans.append(item["scan"])
    return sorted(set(scans))


def align_file(in_path: str | os.PathLike, out_path: str | os.PathLike, root: str | os.PathLike | None = None,
               decode: str = "marginal") -> int:
    """Align every instruction of ``in_path`` and write ``out_path``; returns the instruction count."""
    from fgr2r.data.episodes import read_items
    from fgr2r.data.graph import NavGraph, connectivity_file

    root = data_root(root)
    items = read_items(in_path)
    if not items:
        raise DataError("holds no items (an empty list): there is nothing to align", file=str(in_path))
    scans = _scans_of(items, str(in_path))
    for k, item in enumerate(items):  # an unknown scan is the item's fault, not a missing download
        if not connectivity_file(root, item["scan"]).exists():
            raise DataError(f"unknown scan '{item['scan']}' (no {connectivity_file(root, item['scan'])})",
                            file=str(in_path), item=str(item.get("path_id", k)), field="scan")
    graph = NavGraph.load(root, scans)
    aligner = SubPathAligner.from_data_root(root, graph, decode=decode)
    out = aligner.align_items(items, str(in_path))
    write_json(out_path, out, inputs=[in_path])
    return sum(len(item["chunk_view"]) for item in out)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; the exit code."""
    ap = ArgumentParser(prog="python -m fgr2r.align", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("input", nargs="?", help="FGR2R-format JSON without chunk_view")
    ap.add_argument("-o", "--output", help="where to write the items with chunk_view")
    ap.add_argument("--data-dir", default=None, help="data root (default: $FGR2R_DATA or ./data)")
    ap.add_argument("--decode", default="marginal", choices=["marginal", "viterbi"],
                    help="marginal: most expected exact ends (default); viterbi: best alignment")
    ap.add_argument("--make-train", action="store_true",
                    help="write the generated FGR2R train file into the cache directory")
    ap.add_argument("--parser", default="spacy", help="chunker backend for --make-train (default spacy)")
    ap.add_argument("--force", action="store_true", help="with --make-train: regenerate even if cached")
    args = ap.parse_args(argv)
    if args.make_train and args.input:
        ap.error("--make-train takes no input file")
    if not args.make_train and (not args.input or not args.output):
        ap.error("give IN.json and -o OUT.json (or --make-train)")

    def run() -> None:
        t0 = time.perf_counter()
        if args.make_train:
            path = make_generated_train(args.data_dir, parser=args.parser, overwrite=args.force,
                                        log=lambda m: print(m, file=sys.stderr), progress=True)
            print(f"generated train file: {path} ({time.perf_counter() - t0:.1f}s)")
            return
        checked_target(args.output, [args.input])  # a bad -o (or the input itself) fails now, not after the alignment
        n = align_file(args.input, args.output, args.data_dir, args.decode)
        print(f"aligned {n} instructions -> {args.output} ({time.perf_counter() - t0:.1f}s)")

    return run_command(run)


if __name__ == "__main__":
    sys.exit(main())
