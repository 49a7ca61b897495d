"""``python -m fgr2r.chunk_agreement --split val_seen [--parser spacy | --hyp FILE]``

Agreement of chunker output with the released FGR2R ``new_instructions`` of a split: exact
chunking match, same number of chunks, chunk-boundary precision / recall / F1 (boundaries as
positions in the word sequence, so a differing lemma is no boundary error) and corpus BLEU-4.
See :mod:`fgr2r.text.agreement` for the definitions.

Either chunk the split's instructions now with a parser backend (default spaCy), or compare a file
already written by ``python -m fgr2r.chunk`` (``--hyp``), matched by ``path_id`` and position.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from fgr2r.data.episodes import (
    Released,
    load_released,
    parse_new_instructions,
    read_items,
    split_file,
)
from fgr2r.errors import ArgumentParser, DataError, run_command
from fgr2r.text.agreement import Agreement, agreement
from fgr2r.text.chunker import chunk


def hypotheses_from_file(path: str | Path, released: list[Released]) -> list[list[list[str]]]:
    """The ``new_instructions`` of an FGR2R-format file, in the order of ``released``."""
    file = str(path)
    by_id: dict[str, list[list[str]]] = {}
    for k, item in enumerate(read_items(path)):
        name = str(item.get("path_id", k)) if isinstance(item, dict) else str(k)
        if not isinstance(item, dict) or "new_instructions" not in item:
            raise DataError("missing key", file=file, item=name, field="new_instructions")
        for j, c in enumerate(parse_new_instructions(item["new_instructions"], file, name)):
            by_id[f"{name}_{j}"] = c
    missing = [r.instr_id for r in released if r.instr_id not in by_id]
    if missing:
        raise DataError(f"no sub-instructions for {len(missing)} released instructions (first: {missing[0]})",
                        file=file, field="new_instructions")
    return [by_id[r.instr_id] for r in released]


def chunk_released(released: list[Released], parser) -> tuple[list[list[list[str]]], float]:
    """Chunk the released instructions with ``parser``; also the seconds it took."""
    t0 = time.perf_counter()
    hyps = [chunk(s) for s in parser.parse([r.text for r in released])]
    return hyps, time.perf_counter() - t0


def evaluate(split: str, data_dir: str | None = None, parser=None, hyp_file: str | None = None,
             released_file: str | None = None) -> tuple[Agreement, dict]:
    """Agreement on one split; ``extra`` holds the instruction count and, when chunked here, the
    throughput (instructions/s, parse + adapter + chunker)."""
    path = Path(released_file) if released_file else split_file("fgr2r", split, data_dir)
    released = load_released(path)
    extra: dict = {"split": split, "released": str(path)}
    if hyp_file is not None:
        hyps = hypotheses_from_file(hyp_file, released)
        extra["hyp"] = str(hyp_file)
    else:
        hyps, seconds = chunk_released(released, parser)
        extra.update(parser=parser.name, seconds=round(seconds, 2),
                     instructions_per_s=round(len(released) / seconds, 1))
    return agreement(hyps, [r.chunks for r in released]), extra


def main(argv: Sequence[str] | None = None) -> int:
    ap = ArgumentParser(prog="python -m fgr2r.chunk_agreement", description=__doc__.splitlines()[2])
    ap.add_argument("--split", action="append", choices=("val_seen", "val_unseen"),
                    help="split(s) to compare (repeatable; default: both)")
    ap.add_argument("--data-dir", default=None, help="data root (default: $FGR2R_DATA or data/)")
    ap.add_argument("--parser", choices=("spacy", "stanza", "conllu"), default="spacy")
    ap.add_argument("--conllu", default=None, help="recorded parses for --parser conllu")
    ap.add_argument("--spacy-model", default=None, help="spaCy pipeline name or path")
    ap.add_argument("--stanza-dir", default=None, help="Stanza model directory")
    ap.add_argument("--hyp", default=None, help="compare this FGR2R-format file instead of chunking (one split)")
    ap.add_argument("--released", default=None, help="reference file (default: <data>/FGR2R/FGR2R_<split>.json)")
    ap.add_argument("--json", action="store_true", help="also print one JSON line per split")
    args = ap.parse_args(argv)
    splits = args.split or ["val_seen", "val_unseen"]
    if (args.hyp or args.released) and len(splits) != 1:
        ap.error("--hyp and --released need exactly one --split")
    from fgr2r.text.parsers import ParserUnavailableError, get_parser

    def run() -> None:
        parser = None
        if args.hyp is None:
            options = {"spacy": {"model": args.spacy_model}, "stanza": {"model_dir": args.stanza_dir},
                       "conllu": {"conllu": args.conllu}}[args.parser]
            parser = get_parser(args.parser, **options)
        for split in splits:
            result, extra = evaluate(split, args.data_dir, parser, args.hyp, args.released)
            source = f"--hyp {args.hyp}" if args.hyp else f"{parser.name} parser"
            print(result.table(f"{split} ({source})"))
            if "instructions_per_s" in extra:
                print(f"{'throughput':<21}  {extra['instructions_per_s']:.0f} instructions/s")
            if args.json:
                print(json.dumps({**extra, **result.as_dict()}))
            print()

    return run_command(run, ParserUnavailableError)


if __name__ == "__main__":
    sys.exit(main())
