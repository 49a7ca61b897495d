"""``python -m fgr2r.curves RUN_DIR ... [--split val_unseen] [--metric sr] [-o curves.png]``:
learning curves of training runs, as a table (with each run's gain over its last iterations)
and, with ``-o``, a picture.

``python -m fgr2r.curves --budget RUN_DIR ... [--module-evaluation threshold-sr-val_seen] [-o
budget.png]``: the module's effect against budget instead, each setting's ΔSR, ΔnDTW and ΔSPL
against its backbone's baseline at the same number of training updates, with 95 % hierarchical
bootstrap intervals (:mod:`fgr2r.eval.budget`)."""

from __future__ import annotations

import sys
from pathlib import Path

from fgr2r.atomic import save_figure
from fgr2r.errors import ArgumentParser, DataError, count, run_command
from fgr2r.eval.budget import budget_points, budget_table, plot_budget
from fgr2r.eval.curves import METRICS, curves_table, learning_curves, plot_curves

PICTURES = (".png", ".pdf", ".svg")


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.curves", description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", help="run directories")
    parser.add_argument("--split", default="val_unseen")
    parser.add_argument("--metric", default="sr", choices=METRICS)
    parser.add_argument("--last", type=count(1), default=1000,
                        help="report each run's gain over its last N iterations (default 1000)")
    parser.add_argument("--budget", action="store_true",
                        help="the module's effect against budget: each setting against its backbone's baseline "
                             "at the same number of updates (each run one point, at its iterations)")
    parser.add_argument("--module-evaluation", default=None, metavar="NAME",
                        help="with --budget: read runs with the module from their evaluation folder eval/*_NAME "
                             "(e.g. threshold-sr-val_seen, the shift threshold chosen on val_seen)")
    parser.add_argument("--resamples", type=count(1), default=10000, help="with --budget: bootstrap resamples")
    parser.add_argument("-o", "--output", default=None, help="write the picture here (.png, .pdf, .svg)")
    args = parser.parse_args(argv)

    def run() -> None:
        if args.output and Path(args.output).suffix.lower() not in PICTURES:  # before reading any run
            raise DataError(f"cannot draw a picture in {Path(args.output).suffix or 'a file without an extension'}; "
                            f"give a name ending in {', '.join(PICTURES)}", file=args.output)
        if args.budget:
            points, notes = budget_points(args.runs, args.split, args.module_evaluation, args.resamples)
            print(budget_table(points, notes, args.split, resamples=args.resamples))
            if args.output:
                save_figure(plot_budget(points), args.output, dpi=130)
                print(f"wrote {args.output}")
            return
        if args.module_evaluation:
            raise DataError("--module-evaluation reads the runs of --budget: give --budget too")
        curves = learning_curves(args.runs, args.split, args.metric)
        print(curves_table(curves, args.last))
        if args.output:
            save_figure(plot_curves(curves), args.output, dpi=130)
            print(f"wrote {args.output}")

    return run_command(run)


if __name__ == "__main__":
    sys.exit(main())
