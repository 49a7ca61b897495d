"""``python -m fgr2r.download [--features] [--only NAME ...] [--list] [--mirror URL]``: fetch
connectivity graphs, R2R, FGR2R and REVERIE's object annotations (and, with ``--features``, the
ResNet-152 feature TSV) from their official locations into the data root, each file checked
against the sha256 pinned in ``fgr2r/data/manifest.json``; a rerun resumes. The fetching and
checking: :mod:`fgr2r.data.download`."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from fgr2r.data.download import (
    MANIFEST_PATH,
    MIRROR_ENV,
    NOT_PINNED,
    DownloadError,
    Entry,
    download,
    load_manifest,
    pin,
    select,
    status,
)
from fgr2r.errors import ArgumentParser, count, number, run_command
from fgr2r.paths import DATA_ENV, data_root


def _parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="python -m fgr2r.download",
        description="Download connectivity graphs, R2R, FGR2R, REVERIE objects (and optionally "
                    "the ResNet-152 features) from their official locations, sha256-checked.")
    parser.add_argument("--data-dir", help=f"data root (default: ${DATA_ENV} or ./data)")
    parser.add_argument("--features", action="store_true",
                        help="also fetch features/ResNet-152-imagenet.tsv (a ~3 GB zip)")
    parser.add_argument("--objects", action=argparse.BooleanOptionalAction, default=True,
                        help="fetch the REVERIE object annotations (default: yes)")
    parser.add_argument("--only", nargs="+", metavar="NAME",
                        help="just these groups, file names or patterns (e.g. R2R, 'objects/17D*')")
    parser.add_argument("--list", action="store_true", help="show what would be fetched, and stop")
    parser.add_argument("--mirror", help=f"fetch from URL/<name> instead (default: ${MIRROR_ENV})")
    parser.add_argument("--workers", type=count(1), default=16,
                        help="parallel requests for the per-viewpoint object files")
    parser.add_argument("--timeout", type=number(above=0), default=60.0, help="socket timeout, seconds")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--keep-archives", action="store_true",
                        help="keep the feature zip after extracting it")
    parser.add_argument("--manifest", help="another manifest (default: the packaged one)")
    parser.add_argument("--pin-from", metavar="DIR",
                        help="maintainers: record sha256/size of the files in DIR "
                             "into the manifest")
    return parser


def _print_list(entries: Sequence[Entry], root: Path) -> None:
    for entry in entries:
        size = f"{entry.size:>10}" if entry.size is not None else f"{'?':>10}"
        pinned = "" if entry.pinned else f"  ({NOT_PINNED})"
        print(f"{status(entry, root):<9} {size}  {entry.name:<46} {entry.url}{pinned}")


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)

    def run() -> None:
        if args.pin_from:
            changed = pin(args.manifest or MANIFEST_PATH, args.pin_from)
            print(f"pinned {changed} entries from {args.pin_from}")
            return
        if args.list:
            entries = select(load_manifest(args.manifest), args.only,
                             features=args.features, objects=args.objects)
            _print_list(entries, data_root(args.data_dir))
            return
        download(args.only, args.data_dir, args.mirror, manifest=args.manifest,
                 features=args.features, objects=args.objects, workers=args.workers,
                 timeout=args.timeout, progress=not args.no_progress)

    return run_command(run, DownloadError, interrupted="interrupted; rerun the same command to resume")


if __name__ == "__main__":
    sys.exit(main())
