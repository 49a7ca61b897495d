"""``python -m fgr2r.chunk IN.json -o OUT.json [--parser spacy|stanza|conllu] [--conllu F]``

Turn an R2R-format file into FGR2R format: every item gains ``new_instructions``, per instruction
its sub-instructions (lists of lower-cased lemmatised words), written as the released files write
it: the Python-literal string of the list. Every instruction of an item is chunked (the released
script took only the first three; R2R items have three, val_seen path 757 has four).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence

from fgr2r.atomic import checked_target, write_json
from fgr2r.data.episodes import item_instructions, read_items
from fgr2r.errors import ArgumentParser, DataError, run_command
from fgr2r.text.chunker import chunk
from fgr2r.text.parsers import MAX_TEXT_CHARS

BATCH = 256  # instructions per parser call (the progress bar's step)


def instruction_texts(items: list, file: str) -> list[tuple[int, str, int, str]]:
    """(item index, item name, position, text) of every instruction, with a clear error on bad input."""
    out = []
    for k, item in enumerate(items):
        name, texts = item_instructions(item, file, k)
        for j, text in enumerate(texts):
            if len(text) > MAX_TEXT_CHARS:
                raise DataError(f"instruction {j} has {len(text)} characters; the chunker takes at most "
                                f"{MAX_TEXT_CHARS}", file=file, item=name, field="instructions")
            out.append((k, name, j, text))
    return out


def chunk_items(items: list, parser, file: str = "<items>", progress: bool = True) -> list[dict]:
    """Copies of R2R-format ``items`` with ``new_instructions`` added, chunked with ``parser``."""
    from tqdm import tqdm

    where = instruction_texts(items, file)
    chunks: list[list[list[str]]] = []
    with tqdm(total=len(where), unit="instr", desc="chunking", disable=not progress) as bar:
        for start in range(0, len(where), BATCH):
            batch = [text for *_, text in where[start:start + BATCH]]
            chunks += [chunk(sentences) for sentences in parser.parse(batch)]
            bar.update(len(batch))
    per_item: list[list] = [[] for _ in items]
    for (k, name, j, _), c in zip(where, chunks):
        if not c:
            raise DataError(f"instruction {j} has no words to chunk", file=file, item=name, field="instructions")
        per_item[k].append(c)
    return [{**item, "new_instructions": str(subs)} for item, subs in zip(items, per_item)]


def _parser(args):
    from fgr2r.text.parsers import get_parser

    name = args.parser or ("conllu" if args.conllu else "spacy")
    if name == "conllu":
        if not args.conllu:
            raise SystemExit("error: --parser conllu needs --conllu FILE")
        return get_parser("conllu", conllu=args.conllu)
    if name == "stanza":
        return get_parser("stanza", model_dir=args.stanza_dir)
    return get_parser("spacy", model=args.spacy_model)


def main(argv: Sequence[str] | None = None) -> int:
    ap = ArgumentParser(prog="python -m fgr2r.chunk", description=__doc__.split("\n\n")[0].strip("`"))
    ap.add_argument("input", help="R2R-format JSON file (a list of items with 'instructions')")
    ap.add_argument("-o", "--output", required=True, help="FGR2R-format JSON file to write")
    ap.add_argument("--parser", choices=("spacy", "stanza", "conllu"), default=None,
                    help="parser backend (default: spacy, or conllu when --conllu is given)")
    ap.add_argument("--conllu", default=None, help="recorded parses, one document per instruction")
    ap.add_argument("--spacy-model", default=None, help="spaCy pipeline name or path ($FGR2R_SPACY_MODEL)")
    ap.add_argument("--stanza-dir", default=None, help="Stanza model directory ($FGR2R_STANZA_DIR)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    from fgr2r.text.parsers import ParserUnavailableError

    def run() -> None:
        inputs = [args.input, args.conllu]
        checked_target(args.output, inputs)  # a bad -o (or one of the inputs) fails now, not after the chunking
        items = read_items(args.input)
        instruction_texts(items, args.input)  # fail on bad input before loading a parser
        parser = _parser(args)
        t0 = time.perf_counter()
        out = chunk_items(items, parser, args.input, progress=not args.quiet)
        seconds = time.perf_counter() - t0
        write_json(args.output, out, inputs=inputs, ensure_ascii=False, indent=4)
        n = sum(len(item["instructions"]) for item in out)
        print(f"wrote {len(out)} items ({n} instructions) to {args.output}: "
              f"{n / max(seconds, 1e-9):.0f} instructions/s with the {parser.name} parser")

    return run_command(run, ParserUnavailableError)


if __name__ == "__main__":
    sys.exit(main())
