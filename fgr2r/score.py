"""``python -m fgr2r.score TRAJ.json|RUN_DIR --split val_unseen``: score a leaderboard-format trajectory file.

A run folder scores its own evaluation of the split (``--eval NAME`` under ``RUN_DIR/eval``, else
the best checkpoint's, else the latest, as ``python -m fgr2r.plot``). A run's file, or a run
folder, is scored on the data root the run used (its ``config.yaml``) unless ``--data-dir`` says
otherwise: a synthetic-world run's trajectories need the synthetic world.

Prints PL, NE, OSR, SR, SPL, nDTW, SDTW and CLS (official semantics, see ``fgr2r.eval.metrics``),
or with ``--json`` one JSON object with keys ``pl ne osr sr spl ndtw sdtw cls n``.
R4R: ``--dataset r4r`` reads ``<data root>/R4R/R4R_<split>.json`` (``python -m fgr2r.r4r``
writes it) or the file given by ``--r4r-file``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from omegaconf import OmegaConf

from fgr2r.data.episodes import load_r2r, read_items, split_file
from fgr2r.data.graph import NavGraph
from fgr2r.errors import ArgumentParser, DataError, run_command
from fgr2r.eval.analysis import find_evaluation
from fgr2r.eval.metrics import METRIC_KEYS
from fgr2r.eval.score import score_file

LABELS = {"pl": "PL (m)", "ne": "NE (m)", "osr": "OSR", "sr": "SR", "spl": "SPL", "ndtw": "nDTW",
          "sdtw": "SDTW", "cls": "CLS"}


def format_table(summary: dict) -> str:
    head = " ".join(f"{LABELS[k]:>8}" for k in METRIC_KEYS)
    row = " ".join(f"{summary[k]:>8.4f}" for k in METRIC_KEYS)
    return f"{head}\n{row}\n({summary['n']} episodes)"


def run_folder_of(path: Path) -> Path | None:
    """The training run ``path`` belongs to (itself or the nearest folder above it with the run's
    ``config.yaml`` and ``run.json``), or None."""
    for folder in (path, *path.resolve().parents):
        if (folder / "config.yaml").is_file() and (folder / "run.json").is_file():
            return folder
    return None


def resolve_inputs(path: Path, split: str, eval_name: str | None, data_dir: str | None) -> tuple[Path, str | None]:
    """(the trajectory file to score, the data root): a run folder gives its evaluation's file; a
    run's file (or folder) gives the run's data root when ``data_dir`` is None."""
    if path.is_dir():
        if run_folder_of(path) != path:
            raise DataError("not a run folder (no config.yaml and run.json) nor a trajectory file", file=str(path))
        folder, why = find_evaluation(path, split, eval_name)
        path = folder / f"trajectories_{split}.json"
        print(f"scoring {path} ({why})", file=sys.stderr)
    run = run_folder_of(path) if data_dir is None else None
    if run is not None:
        data_dir = str(OmegaConf.load(run / "config.yaml").data.root)
        print(f"data: {data_dir} (the run's, from {run / 'config.yaml'}; --data-dir overrides)", file=sys.stderr)
    return path, data_dir


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.score", description=__doc__.split("\n\n")[0])
    parser.add_argument("trajectories", help="leaderboard-format JSON: [{instr_id, trajectory}, ...], or a run folder")
    parser.add_argument("--split", required=True, help="val_seen, val_unseen, train (not test: no paths)")
    parser.add_argument("--data-dir", default=None,
                        help="data root (default: the run's, for a run's file; else $FGR2R_DATA or data/)")
    parser.add_argument("--eval", default=None, help="with a run folder: the evaluation under RUN_DIR/eval to score")
    parser.add_argument("--dataset", choices=("r2r", "r4r"), default="r2r")
    parser.add_argument("--r4r-file", default=None, help="R4R JSON (default: <data root>/R4R/R4R_<split>.json)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)

    def run() -> None:
        trajectories, data_dir = resolve_inputs(Path(args.trajectories), args.split, args.eval, args.data_dir)
        if args.dataset == "r4r":
            source = args.r4r_file or split_file("r4r", args.split, data_dir)
        else:
            source = split_file("r2r", args.split, data_dir)
        items = read_items(source)
        if not items:
            raise DataError("holds no items (an empty list): there is nothing to score against", file=str(source))
        scans = sorted({i["scan"] for i in items if isinstance(i, dict) and "scan" in i})
        graph = NavGraph.load(data_dir, scans)
        episodes = load_r2r(args.split, data_dir, graph, file=source)
        result = score_file(graph, episodes, trajectories)
        if result.ignored_ids:
            print(f"warning: ignored {len(result.ignored_ids)} instr_id(s) not in the split, "
                  f"e.g. {result.ignored_ids[0]}", file=sys.stderr)
        if args.json:
            print(json.dumps({k: result.summary[k] for k in (*METRIC_KEYS, "n")}))
        else:
            print(format_table(result.summary))

    return run_command(run)


if __name__ == "__main__":
    sys.exit(main())
