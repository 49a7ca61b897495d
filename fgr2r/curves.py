"""``python -m fgr2r.curves RUN_DIR ... [--split val_unseen] [--metric sr] [-o curves.png]``:
learning curves of training runs, as a table (with each run's gain over its last iterations)
and, with ``-o``, a picture."""

from __future__ import annotations

import sys
from pathlib import Path

from fgr2r.atomic import save_figure
from fgr2r.errors import ArgumentParser, DataError, count, run_command
from fgr2r.eval.curves import METRICS, curves_table, learning_curves, plot_curves

PICTURES = (".png", ".pdf", ".svg")


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.curves", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories")
    parser.add_argument("--split", default="val_unseen")
    parser.add_argument("--metric", default="sr", choices=METRICS)
    parser.add_argument("--last", type=count(1), default=1000,
                        help="report each run's gain over its last N iterations (default 1000)")
    parser.add_argument("-o", "--output", default=None, help="write the picture here (.png, .pdf, .svg)")
    args = parser.parse_args(argv)

    def run() -> None:
        if args.output and Path(args.output).suffix.lower() not in PICTURES:  # before reading any run
            raise DataError(f"cannot draw a picture in {Path(args.output).suffix or 'a file without an extension'}; "
                            f"give a name ending in {', '.join(PICTURES)}", file=args.output)
        curves = learning_curves(args.runs, args.split, args.metric)
        print(curves_table(curves, args.last))
        if args.output:
            save_figure(plot_curves(curves), args.output, dpi=130)
            print(f"wrote {args.output}")

    return run_command(run)


if __name__ == "__main__":
    sys.exit(main())
