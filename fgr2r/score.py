"""``python -m fgr2r.score TRAJ.json --split val_unseen``: score a leaderboard-format trajectory file.

Prints PL, NE, OSR, SR, SPL, nDTW, SDTW and CLS (official semantics, see ``fgr2r.eval.metrics``),
or with ``--json`` one JSON object with keys ``pl ne osr sr spl ndtw sdtw cls n``.
R4R: ``--dataset r4r`` reads ``<data root>/R4R/R4R_<split>.json`` (``python -m fgr2r.r4r``
writes it) or the file given by ``--r4r-file``.
"""

from __future__ import annotations

import json
import sys

from fgr2r.data.episodes import load_r2r, read_items, split_file
from fgr2r.data.graph import NavGraph
from fgr2r.errors import ArgumentParser, run_command
from fgr2r.eval.metrics import METRIC_KEYS
from fgr2r.eval.score import score_file

LABELS = {"pl": "PL (m)", "ne": "NE (m)", "osr": "OSR", "sr": "SR", "spl": "SPL", "ndtw": "nDTW",
          "sdtw": "SDTW", "cls": "CLS"}


def format_table(summary: dict) -> str:
    head = " ".join(f"{LABELS[k]:>8}" for k in METRIC_KEYS)
    row = " ".join(f"{summary[k]:>8.4f}" for k in METRIC_KEYS)
    return f"{head}\n{row}\n({summary['n']} episodes)"


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.score", description=__doc__.splitlines()[0])
    parser.add_argument("trajectories", help="leaderboard-format JSON: [{instr_id, trajectory}, ...]")
    parser.add_argument("--split", required=True, help="val_seen, val_unseen, train (not test: no paths)")
    parser.add_argument("--data-dir", default=None, help="data root (default: $FGR2R_DATA or data/)")
    parser.add_argument("--dataset", choices=("r2r", "r4r"), default="r2r")
    parser.add_argument("--r4r-file", default=None, help="R4R JSON (default: <data root>/R4R/R4R_<split>.json)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)

    def run() -> None:
        if args.dataset == "r4r":
            source = args.r4r_file or split_file("r4r", args.split, args.data_dir)
        else:
            source = split_file("r2r", args.split, args.data_dir)
        scans = sorted({i["scan"] for i in read_items(source) if isinstance(i, dict) and "scan" in i})
        graph = NavGraph.load(args.data_dir, scans)
        episodes = load_r2r(args.split, args.data_dir, graph, file=source)
        result = score_file(graph, episodes, args.trajectories)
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
