"""``python -m fgr2r.results RUN_DIR ... [--split val_unseen] [-o table.md]``: the with/without
table of evaluated runs (mean ± std over seeds) beside the paper's Table 1 SR."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fgr2r.errors import DataError
from fgr2r.eval.results import results_table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fgr2r.results", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories")
    parser.add_argument("--split", default="val_unseen")
    parser.add_argument("--max-iteration", type=int, default=None,
                        help="ignore evaluations after this iteration (compare runs at one budget)")
    parser.add_argument("-o", "--output", default=None)
    args = parser.parse_args(argv)
    try:
        table = results_table(args.runs, args.split, args.max_iteration)
    except DataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.output:
        Path(args.output).write_text(table + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
