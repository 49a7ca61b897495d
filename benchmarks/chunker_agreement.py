"""Agreement of the spaCy chunker backend with the released FGR2R chunks, and its throughput.

    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/chunker_agreement.py [--data-dir DIR] [--train]
    python benchmarks/chunker_agreement.py --token-cache [--split val_seen]   # while iterating

Prints the agreement table of val_seen (the tuning split) and val_unseen (held out), then one JSON
line. ``--train`` also chunks all of ``R2R_train.json`` (14,039 instructions) and times it.
``--token-cache`` keeps spaCy's own parses in ``<cache>/spacy_tokens.json`` ($FGR2R_CACHE or
~/.cache/fgr2r) and reuses them, so that only the adapter and the chunker run again (a few
seconds; the throughput figures are then not parse rates and are left out).
"""

from __future__ import annotations

import argparse
import sys
import time

from common import emit, real_data_root

from fgr2r.chunk import chunk_items
from fgr2r.chunk_agreement import evaluate
from fgr2r.data.episodes import read_items
from fgr2r.paths import cache_dir
from fgr2r.text.parsers import get_parser


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--train", action="store_true", help="also time chunking R2R_train.json")
    ap.add_argument("--token-cache", action="store_true", help="reuse spaCy parses cached in the cache dir")
    ap.add_argument("--split", action="append", choices=("val_seen", "val_unseen"),
                    help="split(s) to score (default both)")
    args = ap.parse_args(argv)
    root = real_data_root(args.data_dir)
    t0 = time.perf_counter()
    token_cache = cache_dir() / "spacy_tokens.json" if args.token_cache else None
    parser = get_parser("spacy", token_cache=token_cache)
    figures: dict = {"benchmark": "chunker_agreement", "parser": f"spacy:{parser.model}",
                     "load_s": round(time.perf_counter() - t0, 2), "token_cache": bool(token_cache)}
    for split in args.split or ("val_seen", "val_unseen"):
        result, extra = evaluate(split, str(root), parser)
        print(result.table(f"{split} (spaCy {parser.model})"))
        figures[split] = {k: round(v, 4) if isinstance(v, float) else v for k, v in result.as_dict().items()}
        if token_cache is None:
            print(f"{'throughput':<21}  {extra['instructions_per_s']:.0f} instructions/s")
            figures[split]["instructions_per_s"] = extra["instructions_per_s"]
        print()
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
