"""Agreement of the spaCy chunker backend with the released FGR2R chunks, and its throughput.

    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/chunker_agreement.py [--data-dir DIR] [--train]

Prints the agreement table of val_seen (the tuning split) and val_unseen (held out), then one JSON
line. ``--train`` also chunks all of ``R2R_train.json`` (14,039 instructions) and times it.
"""

from __future__ import annotations

import argparse
import sys
import time

from common import emit, real_data_root

from fgr2r.chunk import chunk_items
from fgr2r.chunk_agreement import evaluate
from fgr2r.data.episodes import read_items
from fgr2r.text.parsers import get_parser


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--train", action="store_true", help="also time chunking R2R_train.json")
    args = ap.parse_args(argv)
    root = real_data_root(args.data_dir)
    t0 = time.perf_counter()
    parser = get_parser("spacy")
    figures: dict = {"benchmark": "chunker_agreement", "parser": f"spacy:{parser.model}",
                     "load_s": round(time.perf_counter() - t0, 2)}
    for split in ("val_seen", "val_unseen"):
        result, extra = evaluate(split, str(root), parser)
        print(result.table(f"{split} (spaCy {parser.model})"))
        print(f"{'throughput':<21}  {extra['instructions_per_s']:.0f} instructions/s\n")
        figures[split] = {**{k: round(v, 4) if isinstance(v, float) else v for k, v in result.as_dict().items()},
                          "instructions_per_s": extra["instructions_per_s"]}
    if args.train:
        items = read_items(root / "R2R" / "R2R_train.json")
        t0 = time.perf_counter()
        out = chunk_items(items, parser, "R2R_train.json", progress=False)
        seconds = time.perf_counter() - t0
        n = sum(len(item["instructions"]) for item in out)
        figures["train"] = {"instructions": n, "seconds": round(seconds, 1), "instructions_per_s": round(n / seconds, 1)}
    emit(figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
