"""Agreement of the automatic sub-path aligner with the human FGR2R annotations.

    python benchmarks/aligner_agreement.py [--data-dir DIR] [--decode marginal|viterbi]
    python benchmarks/aligner_agreement.py --fit [--l2 0.01]     # refit on val_seen, print the table
    python benchmarks/aligner_agreement.py --cv 5                # 5-fold by-scan CV within val_seen

For val_seen (tuning split) and val_unseen (held out): exact match of every sub-path end but the
last (the goal by construction), mean absolute end error (viewpoints), and the fraction of
instructions with every end right, for the aligner and for the proportional baseline (split by
sub-instruction word counts). Also the time to align every instruction of a split. The last line
is one JSON object.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from common import emit, real_data_root

from fgr2r.data.aligner import (
    ObjectIndex,
    SubPathAligner,
    decode,
    end_agreement,
    fit_weights,
    proportional_sub_paths,
)
from fgr2r.data.episodes import load_fgr2r
from fgr2r.data.graph import NavGraph


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--decode", default="marginal", choices=["marginal", "viterbi"])
    ap.add_argument("--fit", action="store_true", help="refit the weights on val_seen and print them")
    ap.add_argument("--l2", type=float, default=1e-2)
    ap.add_argument("--cv", type=int, default=0, help="k-fold by-scan cross-validation within val_seen")
    args = ap.parse_args(argv)

    root = real_data_root(args.data_dir)
    graph = NavGraph.load(root)
    aligner = SubPathAligner(graph, ObjectIndex(root / "objects"), decode=args.decode)
    splits = {s: load_fgr2r(s, root, graph, require_fine_grained=True) for s in ("val_seen", "val_unseen")}
    problems = {s: [aligner.problem(e.sub_instructions, e.scan, e.path, e.heading) for e in eps]
                for s, eps in splits.items()}
    refs = {s: [e.sub_paths for e in eps] for s, eps in splits.items()}

    if args.fit:
        t0 = time.perf_counter()
        aligner.weights = fit_weights(problems["val_seen"], refs["val_seen"], l2=args.l2)
        print(f"fitted on val_seen in {time.perf_counter() - t0:.1f}s; weight table:")
        print("DEFAULT_WEIGHT_TABLE: dict[str, float] = {")
        for k, v in aligner.weights.to_dict().items():
            print(f'    "{k}": {v},')
        print("}")

    figures: dict = {"benchmark": "aligner_agreement", "decode": args.decode}
    if args.cv:
        eps = splits["val_seen"]
        scans = sorted({e.scan for e in eps})
        np.random.default_rng(0).shuffle(scans)
        fold = {s: k % args.cv for k, s in enumerate(scans)}
        preds = [None] * len(eps)
        for k in range(args.cv):
            tr = [i for i, e in enumerate(eps) if fold[e.scan] != k]
            w = fit_weights([problems["val_seen"][i] for i in tr], [refs["val_seen"][i] for i in tr], l2=args.l2)
            for i, e in enumerate(eps):
                if fold[e.scan] == k:
                    preds[i] = decode(problems["val_seen"][i].scores(w), args.decode)
        cv = end_agreement(preds, refs["val_seen"])
        print(f"val_seen {args.cv}-fold by-scan CV: exact ends {cv['exact']:.1%}, MAE {cv['mae']:.3f}")
        figures["val_seen_cv_exact"] = round(cv["exact"], 4)

    print(f"{'split':11s} {'method':13s} {'ends':>5s} {'exact':>7s} {'MAE':>6s} {'instr':>7s}")
    for split, eps in splits.items():
        t0 = time.perf_counter()
        pred = aligner.align_episodes(eps)
        seconds = time.perf_counter() - t0
        base = [proportional_sub_paths([len(w) for w in e.sub_instructions], len(e.path)) for e in eps]
        for name, p in (("aligner", pred), ("proportional", base)):
            m = end_agreement(p, refs[split])
            print(f"{split:11s} {name:13s} {m['ends']:5d} {m['exact']:7.1%} {m['mae']:6.3f} "
                  f"{m['instructions_exact']:7.1%}")
            figures[f"{split}_{name}_exact"] = round(m["exact"], 4)
            figures[f"{split}_{name}_mae"] = round(m["mae"], 4)
        figures[f"{split}_instructions"] = len(eps)
        figures[f"{split}_align_seconds"] = round(seconds, 2)
    emit(figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
