"""``python -m fgr2r.plot RUN_DIR --split val_unseen --instr-id 4332_0``: trajectory pictures.

Reads an evaluation of the run (``RUN_DIR/eval/<name>``: ``--eval NAME``, else the best
checkpoint's, else the latest; as ``python -m fgr2r.analyze``) and draws each chosen episode on
its floor plan (``fgr2r.viz.trajectory``). Batch modes: ``--best N`` / ``--worst N`` (by nDTW, or
``--by ne``: navigation error, lower is better) and ``--random N`` (``--seed``). PNGs go to
``RUN_DIR/plots`` or ``--out``; each picture's title and printed line give the episode's nDTW and
NE, and with ``--best/--worst`` its rank by the ranking score.
"""

from __future__ import annotations

import random
import sys
from collections.abc import Mapping
from pathlib import Path

from fgr2r.data.graph import NavGraph
from fgr2r.errors import ArgumentParser, DataError, count, run_command
from fgr2r.eval.analysis import load_evaluation, load_split_episodes
from fgr2r.eval.score import score
from fgr2r.run.config import read_run_config
from fgr2r.viz.trajectory import plot_episode

HIGHER_IS_BETTER = {"ndtw": True, "ne": False}


def rank_episodes(per_episode: Mapping[str, Mapping[str, float]], by: str = "ndtw") -> list[str]:
    """instr_ids best first by ``by`` (ties by instr_id, so the order is reproducible)."""
    if by not in HIGHER_IS_BETTER:
        raise ValueError(f"cannot rank by '{by}'; known: {', '.join(HIGHER_IS_BETTER)}")
    sign = -1.0 if HIGHER_IS_BETTER[by] else 1.0
    return sorted(per_episode, key=lambda i: (sign * per_episode[i][by], i))


def episode_scores(metrics: Mapping[str, float], by: str = "ndtw") -> str:
    """``nDTW 0.412, NE 5.30 m`` with the ranking score ``by`` first."""
    shown = {"ndtw": f"nDTW {metrics['ndtw']:.3f}", "ne": f"NE {metrics['ne']:.2f} m"}
    return ", ".join([shown[by]] + [v for k, v in shown.items() if k != by])


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.plot", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir")
    parser.add_argument("--split", default="val_unseen")
    parser.add_argument("--eval", "--eval-dir", dest="eval", default=None,
                        help="evaluation folder under RUN_DIR/eval (default: the best checkpoint's, else the latest)")
    parser.add_argument("--instr-id", nargs="*", default=[])
    parser.add_argument("--best", type=count(0), default=0)
    parser.add_argument("--worst", type=count(0), default=0)
    parser.add_argument("--by", choices=sorted(HIGHER_IS_BETTER), default="ndtw", help="ranking of --best/--worst")
    parser.add_argument("--random", type=count(0), default=0)
    parser.add_argument("--seed", type=count(0), default=0)
    parser.add_argument("--data-dir", default=None, help="data root (default: the run's)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    return run_command(lambda: _plot(args))


def _plot(args) -> None:
    """The chosen episodes' pictures, one PNG each; their paths and scores printed."""
    run = Path(args.run_dir)
    if not run.is_dir():
        raise DataError("no such run directory", file=str(run))
    if not (run / "config.yaml").exists():
        raise DataError("not a run directory (no config.yaml)", file=str(run / "config.yaml"))
    cfg = read_run_config(run / "config.yaml", ("data.root",))
    ev = load_evaluation(run, args.split, args.eval)
    root = args.data_dir or cfg.data.root
    graph = NavGraph.load(root)
    by_id = {e.instr_id: e for e in load_split_episodes(args.split, root, graph) if e.instr_id in ev.trajectories}
    chosen = list(args.instr_id)
    per = score(graph, list(by_id.values()), ev.trajectories).per_episode
    ranked = rank_episodes(per, args.by)
    notes = {iid: f"best {k + 1} of {len(ranked)} by {args.by}" for k, iid in enumerate(ranked[: args.best])}
    notes.update({iid: f"worst {k + 1} of {len(ranked)} by {args.by}" for k, iid in enumerate(ranked[::-1][: args.worst])})
    chosen += ranked[: args.best] + ranked[::-1][: args.worst]
    if args.random:
        chosen += random.Random(args.seed).sample(sorted(by_id), min(args.random, len(by_id)))
    if not chosen:
        raise DataError("name episodes with --instr-id, or ask for --best/--worst/--random N")
    out = Path(args.out) if args.out else run / "plots"
    for iid in dict.fromkeys(chosen):
        if iid not in by_id:
            raise DataError(f"not in the evaluation of {args.split}", file=str(ev.folder), item=iid,
                            field="instr_id")
        path = out / f"{args.split}_{iid}.png"
        scores = episode_scores(per[iid], args.by)
        rank = f", {notes[iid]}" if iid in notes else ""
        fig = plot_episode(graph, by_id[iid], ev.trajectories[iid], ev.steps.get(iid), path,
                           title=f"{iid}  {cfg.agent.name} subinstr={cfg.subinstr}  {scores}{rank}  ({ev.folder.name})")
        import matplotlib.pyplot as plt

        plt.close(fig)
        print(f"{path}  {scores}{rank}")


if __name__ == "__main__":
    sys.exit(main())
