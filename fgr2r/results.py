"""``python -m fgr2r.results RUN_DIR ... [--split val_unseen] [-o table.md]``: the with/without
table of evaluated runs (mean ± std over seeds) beside the paper's Table 1 SR."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fgr2r.errors import run_command
from fgr2r.eval.results import results_table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fgr2r.results", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories")
    parser.add_argument("--split", default="val_unseen")
    parser.add_argument("--max-iteration", type=int, default=None,
                        help="ignore evaluations after this iteration (compare runs at one budget)")
    parser.add_argument("-o", "--output", default=None)
    args = parser.parse_args(argv)

    def run() -> None:
        table = results_table(args.runs, args.split, args.max_iteration)
        print(table)
        if args.output:
            Path(args.output).write_text(table + "\n")
            print(f"wrote {args.output}")

    return run_command(run)


if __name__ == "__main__":
    sys.exit(main())
