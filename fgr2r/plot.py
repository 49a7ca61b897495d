"""``python -m fgr2r.plot RUN_DIR --split val_unseen --instr-id 4332_0``: trajectory pictures.

Reads an evaluation of the run (``RUN_DIR/eval/<name>``: the newest unless ``--eval NAME``) and
draws each chosen episode on its floor plan (``fgr2r.viz.trajectory``). Batch modes:
``--best N`` / ``--worst N`` (by nDTW) and ``--random N``. PNGs go to ``RUN_DIR/plots`` or ``--out``.
"""

from __future__ import annotations

import argparse
import random
import sys
from pathlib import Path

from omegaconf import OmegaConf

from fgr2r.data.episodes import load_fgr2r, load_r2r, split_file
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError, read_json
from fgr2r.eval.score import score
from fgr2r.viz.trajectory import plot_episode


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fgr2r.plot", description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--split", default="val_unseen")
    parser.add_argument("--eval", default=None, help="evaluation folder under RUN_DIR/eval (default: newest)")
    parser.add_argument("--instr-id", nargs="*", default=[])
    parser.add_argument("--best", type=int, default=0)
    parser.add_argument("--worst", type=int, default=0)
    parser.add_argument("--random", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data-dir", default=None, help="data root (default: the run's)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    try:
        run = Path(args.run_dir)
        cfg = OmegaConf.load(run / "config.yaml")
        evals = sorted((run / "eval").glob("*/trajectories_%s.json" % args.split), key=lambda p: p.stat().st_mtime)
        if args.eval:
            evals = [run / "eval" / args.eval / f"trajectories_{args.split}.json"]
        if not evals or not evals[-1].exists():
            raise DataError(f"no evaluation of {args.split} here (run python -m fgr2r.eval)", file=str(run / "eval"))
        folder = evals[-1].parent
        board = {e["instr_id"]: [s[0] for s in e["trajectory"]] for e in read_json(evals[-1])}
        steps_file = folder / f"steps_{args.split}.json"
        steps = read_json(steps_file) if steps_file.exists() else {}
        root = args.data_dir or cfg.data.root
        graph = NavGraph.load(root)
        fine = split_file("fgr2r", args.split, root).exists()
        episodes = load_fgr2r(args.split, root, graph) if fine else load_r2r(args.split, root, graph)
        by_id = {e.instr_id: e for e in episodes if e.instr_id in board}
        chosen = list(args.instr_id)
        if args.best or args.worst:
            per = score(graph, list(by_id.values()), board).per_episode
            ranked = sorted(per, key=lambda i: per[i]["ndtw"])
            chosen += ranked[::-1][: args.best] + ranked[: args.worst]
        if args.random:
            chosen += random.Random(args.seed).sample(sorted(by_id), min(args.random, len(by_id)))
        if not chosen:
            raise DataError("name episodes with --instr-id, or ask for --best/--worst/--random N")
        out = Path(args.out) if args.out else run / "plots"
        for iid in chosen:
            if iid not in by_id:
                raise DataError(f"not in the evaluation of {args.split}", item=iid, field="instr_id")
            path = out / f"{args.split}_{iid}.png"
            plot_episode(graph, by_id[iid], board[iid], steps.get(iid), path,
                         title=f"{iid}  {cfg.agent.name} subinstr={cfg.subinstr}  ({folder.name})")
            print(path)
    except DataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
