"""``python -m fgr2r.analyze {shifts,pointer,trace,clusters} RUN_DIR --split val_unseen``: the paper's analyses.

- ``shifts``: TP, TN, FP, FN of the predicted shifts, accuracy, precision, recall, F1 (Table 3),
  counted over the steps where a shift was possible against labels along the agent's own walk,
  and beside it as the paper's Table 3 counts (every step, labels on the reference path's
  timeline; :mod:`fgr2r.eval.shift_diagnostics`).
- ``pointer``: where the predicted pointer goes wrong: its moves by their offset in steps from
  the human sub-path end along the agent's walk, and failed episodes whose pointer reached the
  last sub-instruction too early.
- ``trace``: per sub-instruction, the agent's sub-trajectory, its nDTW against the human
  sub-path and the distance from the sub-path's end to where the agent shifted away.
- ``clusters``: the sub-instructions in ``--clusters`` BLEU clusters ranked by that distance (Table 4).

The evaluation read is ``RUN_DIR/eval/<name>``: ``--eval-dir NAME``, else the best checkpoint's,
else the latest. Results go next to it (``shifts_<split>.json``, ``trace_<split>.{csv,json}``,
``clusters_<split>.{csv,json}``, the BLEU cache) or into ``--out``.
See :mod:`fgr2r.eval.analysis`.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from fgr2r.errors import ArgumentParser, DataError, count, run_command
from fgr2r.eval import analysis as an

SHIFT_KEYS = ("tp", "tn", "fp", "fn")


def _data_root(args, ev: an.Evaluation) -> str:
    if args.data_dir:
        return args.data_dir
    cfg_file = ev.run_dir / "config.yaml"
    if not cfg_file.exists():
        raise DataError("no config.yaml to find the data root (pass --data-dir)", file=str(cfg_file))
    from fgr2r.run.config import read_run_config

    return str(read_run_config(cfg_file, ("data.root",)).data.root)


def _traces(args, ev: an.Evaluation) -> list[an.SubTrace]:
    from fgr2r.data.graph import NavGraph

    root = _data_root(args, ev)
    graph = NavGraph.load(root)
    episodes = an.load_split_episodes(args.split, root, graph)
    rows = an.trace(graph, episodes, ev.trajectories, ev.steps)
    if not rows:
        raise DataError(f"no evaluated episode of {args.split} has sub-instructions (is FGR2R there?)",
                        file=str(ev.folder))
    return rows


def format_shift_row(label: str, s: dict) -> str:
    head = f"{'':<22}{'TP':>7}{'TN':>7}{'FP':>7}{'FN':>7}{'acc':>8}{'P':>8}{'R':>8}{'F1':>8}"
    row = (f"{label:<22}" + "".join(f"{s[k]:>7d}" for k in SHIFT_KEYS)
           + "".join(f"{100 * s[k]:>8.1f}" for k in ("accuracy", "precision", "recall", "f1")))
    return head + "\n" + row


def _walks(args, ev: an.Evaluation):
    from fgr2r.data.graph import NavGraph
    from fgr2r.eval.shift_diagnostics import episode_walks

    root = _data_root(args, ev)
    graph = NavGraph.load(root)
    walks = episode_walks(graph, an.load_split_episodes(args.split, root, graph), ev.trajectories, ev.steps)
    if not walks:
        raise DataError(f"no evaluated episode of {args.split} has sub-paths (is FGR2R there?)", file=str(ev.folder))
    return graph, walks


def cmd_shifts(args, ev: an.Evaluation, out: Path) -> None:
    from fgr2r.eval.shift_diagnostics import paper_confusion

    s = an.shift_confusion(ev.steps)
    saved = ev.summary.get("shift")
    match = None if not saved else all(int(saved[k]) == s[k] for k in SHIFT_KEYS)
    paper = paper_confusion(_walks(args, ev)[1])
    print(format_shift_row(f"{args.split} {ev.folder.name}", s))
    print(format_shift_row("as the paper counts", paper).splitlines()[1])
    print("(rates in %; from the per-step records of", ev.folder, f"[{ev.why}]; the first row over the "
          f"{s['steps']} steps where a shift was possible, labels along the agent's walk; the second over all "
          f"{paper['steps']} steps, labels on the reference path's timeline, {paper['boundaries']} boundaries)")
    if match is False:
        counts = " ".join(f"{k.upper()} {saved[k]}" for k in SHIFT_KEYS)
        print(f"warning: differs from the summary in metrics_{args.split}.json: {counts}", file=sys.stderr)
    elif match:
        print(f"agrees with the summary in metrics_{args.split}.json")
    path = an.write_json(out / f"shifts_{args.split}.json",
                         {**s, "split": args.split, "eval_dir": str(ev.folder), "matches_summary": match,
                          "paper_counting": paper})
    print(path)


def cmd_pointer(args, ev: an.Evaluation, out: Path) -> None:
    from fgr2r.eval.shift_diagnostics import early_last_pointer, shift_timing

    graph, walks = _walks(args, ev)
    timing = shift_timing(graph, walks)
    early = early_last_pointer(graph, walks)
    print(f"{args.split} {ev.folder.name} [{ev.why}]: {timing['moves']} pointer moves; offset in steps from the "
          "nearest step completing the human sub-path along the walk (- early, + late):")
    print("  " + "  ".join(f"{o:+d}: {n}" for o, n in timing["offsets"].items()))
    print(f"  early {100 * timing['early']:.1f} %, on time {100 * timing['on_time']:.1f} %, late "
          f"{100 * timing['late']:.1f} %; moved off a sub-path never completed: {timing['shifted_never_completed']}; "
          f"completed but never left: {timing['completed_never_shifted']}; neither: {timing['never_either']}")
    print(f"  {early['failed']} of {early['episodes']} episodes failed; in {early['early_last_pointer']} "
          f"({100 * early['early_last_pointer_share_of_failed']:.1f} %) the pointer reached the last "
          "sub-instruction before the walk completed the second-to-last sub-path; "
          f"{early['ended_within_one_step']} of those ended within a step of it")
    print(an.write_json(out / f"pointer_{args.split}.json",
                        {"split": args.split, "eval_dir": str(ev.folder), "timing": timing, "early_last": early}))


def cmd_trace(args, ev: an.Evaluation, out: Path) -> list[an.SubTrace]:
    rows = _traces(args, ev)
    summ = an.trace_summary(rows)
    print(f"{args.split} {ev.folder.name} [{ev.why}]: {summ['sub_instructions']} sub-instructions, "
          f"{summ['reached']} read by the agent, {summ['shifted']} left by a shift; over those read: "
          f"mean nDTW {summ['mean_ndtw']:.3f}, mean distance to the sub-path end {summ['mean_distance']:.2f} m")
    print(an.write_csv(out / f"trace_{args.split}.csv", an.trace_table(rows), an.TRACE_COLUMNS))
    print(an.write_json(out / f"trace_{args.split}.json",
                        {"summary": summ, "eval_dir": str(ev.folder),
                         "sub_instructions": [vars(r) for r in rows]}))
    return rows


def _fmt(x: float, spec: str) -> str:
    return "–" if isinstance(x, float) and math.isnan(x) else format(x, spec)


def format_clusters(clusters: list[an.Cluster], show: int = 5) -> str:
    head = f"{'rank':>5}{'dist (m)':>10}{'nDTW':>7}{'freq':>6}{'#vp':>6}  representative"
    lines = [head]
    pick = clusters if len(clusters) <= 2 * show else clusters[:show] + [None] + clusters[-show:]
    for c in pick:
        if c is None:
            lines.append(f"{'...':>5}")
            continue
        lines.append(f"{c.rank:>5}{_fmt(c.mean_distance, '.2f'):>10}{_fmt(c.mean_ndtw, '.3f'):>7}"
                     f"{c.frequency:>6}{c.mean_viewpoints:>6.2f}  {c.representative}")
    return "\n".join(lines)


def cmd_clusters(args, ev: an.Evaluation, out: Path) -> None:
    rows = _traces(args, ev)
    clusters = an.cluster_sub_instructions(rows, args.clusters, None if args.no_cache else out,
                                           progress=not args.quiet)
    print(f"{args.split} {ev.folder.name} [{ev.why}]: {len(clusters)} clusters of {len(rows)} sub-instructions, "
          "ranked by mean distance to the sub-path end (top and bottom five)")
    print(format_clusters(clusters))
    table = an.clusters_as_rows(clusters)
    print(an.write_csv(out / f"clusters_{args.split}.csv", table, an.CLUSTER_COLUMNS))
    print(an.write_json(out / f"clusters_{args.split}.json",
                        {"eval_dir": str(ev.folder), "n_clusters": args.clusters, "clusters": table}))


COMMANDS = {"shifts": cmd_shifts, "pointer": cmd_pointer, "trace": cmd_trace, "clusters": cmd_clusters}


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.analyze", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        p = sub.add_parser(name)
        p.add_argument("run_dir")
        p.add_argument("--split", default="val_unseen")
        p.add_argument("--eval-dir", default=None, help="folder under RUN_DIR/eval (default: the best checkpoint's)")
        p.add_argument("--out", default=None, help="where results go (default: next to the evaluation)")
        p.add_argument("--data-dir", default=None, help="data root (default: the run's)")
        if name == "clusters":
            p.add_argument("--clusters", type=count(1), default=100)
            p.add_argument("--no-cache", action="store_true", help="do not read or write the BLEU matrix cache")
            p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    def run() -> None:
        ev = an.load_evaluation(args.run_dir, args.split, args.eval_dir)
        COMMANDS[args.command](args, ev, Path(args.out) if args.out else ev.folder)

    return run_command(run, ValueError)


if __name__ == "__main__":
    sys.exit(main())
