"""Feature-store command line: ``python -m fgr2r.features <command> ...``.

Commands:

- ``convert-tsv IN.tsv OUT_DIR``: convert the official ``ResNet-152-imagenet.tsv`` (4.4 GB) once
  into a memory-mapped store directory (``features.npy`` + ``keys.json``) that opens in
  milliseconds; see :mod:`fgr2r.data.features`.
- ``build-objects --data-dir DIR --out DIR``: build the object + geometry store that stands in
  for image features where no images exist (:mod:`fgr2r.data.object_features`).
- ``info STORE``: print what a store (directory or small .tsv) holds.

Each command is one ``_add_<name>(subparsers)`` function that registers its parser and its
``run(args) -> int``; a new command (e.g. ``build-objects`` for object features) is one more
such function added to ``_COMMANDS``. Bad input is reported as one line on stderr, exit code 1.
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

from fgr2r.data.features import convert_tsv, open_store
from fgr2r.errors import ArgumentParser, run_command


def _run_convert_tsv(args: argparse.Namespace) -> int:
    store = convert_tsv(args.tsv, args.out_dir, overwrite=args.force, progress=not args.no_progress)
    size_gib = store.array.nbytes / 1024**3
    print(f"wrote {store.path}: {len(store)} viewpoints x {store.num_views} views x {store.dim} "
          f"float32 ({size_gib:.2f} GiB)")
    return 0


def _add_convert_tsv(subparsers) -> None:
    p = subparsers.add_parser(
        "convert-tsv", help="convert the official feature TSV into a memmap store directory",
        description="Convert the official R2R image-feature TSV (no header; scanId, viewpointId, "
                    "image_w, image_h, vfov, base64 float32 (36, D)) into OUT_DIR with "
                    "features.npy (N, 36, D) and keys.json. Streams; written atomically.")
    p.add_argument("tsv", help="input TSV, e.g. img_features/ResNet-152-imagenet.tsv")
    p.add_argument("out_dir", help="output store directory (must not exist unless --force)")
    p.add_argument("--force", action="store_true", help="replace OUT_DIR if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_convert_tsv)


def _run_info(args: argparse.Namespace) -> int:
    store = open_store(args.store)
    print(f"{store.name}: {type(store).__name__}, {len(store)} viewpoints x {store.num_views} "
          f"views x {store.dim} float32")
    source = getattr(store, "source", "")
    if source:
        print(f"source: {source}")
    return 0


def _add_info(subparsers) -> None:
    p = subparsers.add_parser("info", help="describe a feature store")
    p.add_argument("store", help="store directory or small .tsv")
    p.set_defaults(run=_run_info)


def _add_build_objects(subparsers) -> None:
    from fgr2r.data import object_features

    p = subparsers.add_parser("build-objects", help="build the object + geometry feature store",
                              description=object_features.__doc__.splitlines()[0])
    object_features.add_arguments(p)
    p.set_defaults(run=object_features.run)


_COMMANDS: tuple[Callable, ...] = (_add_convert_tsv, _add_build_objects, _add_info)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="python -m fgr2r.features",
                                     description="Build and inspect fgr2r feature stores.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in _COMMANDS:
        add(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the command, return the exit code."""
    args = build_parser().parse_args(argv)
    return run_command(lambda: args.run(args))


if __name__ == "__main__":
    sys.exit(main())
