"""Derive ``fgr2r/text/lemma_table.py`` from val_seen (never val_unseen): the words whose lemma
from the spaCy backend differs from the released FGR2R one in most of their val_seen occurrences.

    python benchmarks/chunker_lemmas.py [--data-dir DIR] [--min-count 2] [--write]

Words are compared position by position in instructions whose word sequences have the same length
(boundaries play no part). A word enters the table when it occurs at least ``--min-count`` times,
the released form is the same in at least two thirds of them, and writing it always would get
more of them right than the backend does. Without ``--write`` the table is printed, not written.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

from common import REPO, emit, real_data_root

from fgr2r.atomic import write_text
from fgr2r.data.episodes import load_released
from fgr2r.text.chunker import word_token
from fgr2r.text.parsers import SpacyParser, normalise_text
from fgr2r.text.spacy_ud import doc_tokens, sentences_to_ud

HEADER = '''"""Words whose released FGR2R lemma differs from what the spaCy backend would write.

Generated from val_seen only by ``python benchmarks/chunker_lemmas.py --write`` (min count {min_count},
two-thirds agreement); do not edit by hand. The reference lemmatizer (StanfordNLP 0.1.2) keeps some
-ing nouns ("sitting", "living" room), strips others ("railing" -> "rail"), and keeps some plurals.
"""

LEMMA_TABLE: dict[str, str] = {{
'''


def derive(data_dir: Path, min_count: int) -> dict[str, str]:
    released = load_released(data_dir / "FGR2R" / "FGR2R_val_seen.json")
    parser = SpacyParser()
    docs = parser._nlp.pipe([normalise_text(r.text) for r in released], batch_size=64)
    seen: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    right: collections.Counter = collections.Counter()  # occurrences the backend already gets right
    for r, doc in zip(released, docs):
        words = [w for s in sentences_to_ud(doc_tokens(doc, parser.verb_lemma), lemma_table={})
                 for w in s if w.deprel != "punct"]
        ref = [t for c in r.chunks for t in c]
        if len(words) != len(ref):
            continue
        for w, t in zip(words, ref):
            seen[w.text.lower()][t] += 1
            right[w.text.lower()] += word_token(w) == t
    table = {}
    for word, counts in sorted(seen.items()):
        n = sum(counts.values())
        best, k = counts.most_common(1)[0]
        if n >= min_count and 3 * k >= 2 * n and k > right[word]:
            table[word] = best
    return table


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--min-count", type=int, default=2)
    ap.add_argument("--write", action="store_true", help="write fgr2r/text/lemma_table.py")
    args = ap.parse_args(argv)
    table = derive(real_data_root(args.data_dir), args.min_count)
    body = HEADER.format(min_count=args.min_count) + "".join(f"    {k!r}: {v!r},\n" for k, v in table.items()) + "}\n"
    if args.write:
        write_text(REPO / "fgr2r" / "text" / "lemma_table.py", body)
    else:
        sys.stdout.write(body)
    emit({"benchmark": "chunker_lemmas", "entries": len(table), "min_count": args.min_count})
    return 0


if __name__ == "__main__":
    sys.exit(main())
