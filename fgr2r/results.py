"""``python -m fgr2r.results RUN_DIR ... [--split val_unseen] [-o table.md] [--keep-into results/r2r]``:
the with/without table of evaluated runs (mean ± std over seeds) beside the paper's values
(Table 1's SR for R2R, its appendix's SR and nDTW for R4R). Runs whose command lines set other
options (``subinstr_module.span=adjacent``) are rows of their own, named in a settings column.

``--against RUN_DIR ...`` prints instead ΔSR, ΔnDTW and ΔSPL of each row of the runs against
the one setting of the ``--against`` runs (A − B, points), with 95 % intervals of a hierarchical
bootstrap over seeds and episodes, paired by instr_id where both sides evaluated the same
episodes (:mod:`fgr2r.eval.compare`), and the number of comparisons the table holds.

``--keep-into DIR`` also copies each run's small text records (config, run.json, overrides,
metrics.jsonl, the evaluations' metrics, the per-episode outcomes of the evaluation the table
reports; no checkpoints or trajectories) into ``DIR/<run name>``,
where the same command regenerates the table without the runs. The table and every run are
checked first: when the table cannot be made (a run without the named evaluation, say), a run is
not an evaluated training run (one still before its first evaluation), two runs have one folder
name (two experiments' ``seed1``) or ``DIR/<run name>`` holds another run's records, nothing is
kept and the error names each such run."""

from __future__ import annotations

import sys

from fgr2r.atomic import write_text
from fgr2r.errors import ArgumentParser, count, number, run_command
from fgr2r.eval.compare import comparison_table
from fgr2r.eval.results import plan_keeping, results_table, write_records


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.results", description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", help="run directories")
    parser.add_argument("--split", default="val_unseen")
    parser.add_argument("--max-iteration", type=count(0), default=None,
                        help="ignore evaluations after this iteration (compare runs at one budget)")
    parser.add_argument("--evaluation", default=None, metavar="NAME",
                        help="each run's evaluation folder eval/*_NAME (e.g. min_steps-2, oracle_shift) "
                             "instead of its best training evaluation")
    parser.add_argument("--module-evaluation", default=None, metavar="NAME",
                        help="as --evaluation, for the runs with the module only (threshold-sr-val_seen: their "
                             "shift threshold chosen on val_seen, the baselines as trained)")
    parser.add_argument("--against", nargs="+", default=None, metavar="RUN_DIR",
                        help="compare each row of the runs with these runs (one setting, its seeds): differences "
                             "with bootstrap intervals")
    parser.add_argument("--resamples", type=count(100), default=10000, help="bootstrap resamples (default 10000)")
    parser.add_argument("--bootstrap-seed", type=count(0), default=0, help="the bootstrap's generator seed (default 0)")
    parser.add_argument("--level", type=number(above=0, maximum=0.9999), default=0.95,
                        help="the intervals' coverage (default 0.95)")
    parser.add_argument("-o", "--output", default=None)
    parser.add_argument("--keep-into", default=None, metavar="DIR",
                        help="copy each run's records into DIR/<run name> (regenerates the table without the runs)")
    args = parser.parse_args(argv)

    def run() -> None:
        # every run checked and read before anything is kept, and the table made: a refusal
        # anywhere keeps nothing, so what is kept always regenerates the table printed beside it
        runs = [*args.runs, *(args.against or [])]
        plan = plan_keeping(runs, args.keep_into, None, args.max_iteration, args.evaluation,
                            args.module_evaluation) if args.keep_into else []
        if args.against:
            table = comparison_table(args.runs, args.against, args.split, args.max_iteration, args.evaluation,
                                     args.resamples, args.bootstrap_seed, args.level, args.module_evaluation)
        else:
            table = results_table(args.runs, args.split, args.max_iteration, args.evaluation, args.module_evaluation)
        for run_dir, dest, records in plan:
            files = write_records(dest, records)
            print(f"kept {len(files)} records of {run_dir} in {dest}")
        print(table)
        if args.output:
            write_text(args.output, table + "\n")
            print(f"wrote {args.output}")

    return run_command(run)


if __name__ == "__main__":
    sys.exit(main())
