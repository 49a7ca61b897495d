"""Augmentation data for training: speaker-generated instructions for sampled paths.

The Speaker-Follower schedule (``shared/docs/agents.md`` §2.4): the follower first trains on
R2R train together with the augmented episodes for ``augment.pretrain_iterations`` updates, then
on R2R train alone (same optimiser state). The augmented file is R2R-format JSON, one
instruction per path (``python -m fgr2r.speak generate``).

With the sub-instruction module the augmented instructions need sub-instructions and sub-paths,
which no human wrote: the chunker splits each instruction and the aligner pairs the pieces with
sub-paths (as for the generated train file). The result is cached by the content of the file,
the parser and the aligner.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path

from fgr2r.data.episodes import Episode, load_fgr2r, load_r2r, read_items
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.paths import cache_dir


def chunk_and_align(items: list[dict], file: str, chunk_fn: Callable[[list[str]], list], aligner) -> list[dict]:
    """R2R-format ``items`` -> FGR2R-format copies: ``new_instructions`` from ``chunk_fn(texts)``
    (per text, sub-instructions of words) and ``chunk_view`` from ``aligner``. A text the chunker
    leaves without words becomes one sub-instruction of its lower-cased words."""
    texts, owners = [], []
    for k, item in enumerate(items):
        if not isinstance(item, dict) or not isinstance(item.get("instructions"), list):
            raise DataError("missing key", file=file, item=str(k), field="instructions")
        for text in item["instructions"]:
            if not isinstance(text, str) or not text.strip():
                raise DataError("empty instruction", file=file, item=str(item.get("path_id", k)), field="instructions")
            texts.append(text)
            owners.append(k)
    chunks = chunk_fn(texts)
    if len(chunks) != len(texts):
        raise DataError(f"the chunk function returned {len(chunks)} results for {len(texts)} instructions", file=file)
    per_item: list[list] = [[] for _ in items]
    for k, text, subs in zip(owners, texts, chunks):
        words = [list(w) for w in subs if w]
        if not words:
            words = ["".join(c if c.isalnum() else " " for c in text.lower()).split() or ["go"]]
        per_item[k].append(words)
    fine = [{**item, "new_instructions": str(subs)} for item, subs in zip(items, per_item)]
    return aligner.align_items(fine, file)


def fine_grained_file(src: str | os.PathLike, data_root: str | os.PathLike, parser: str = "spacy",
                      log: Callable = print) -> Path:
    """The FGR2R version of the R2R-format file ``src`` (chunker + aligner), cached."""
    from fgr2r.text.aligner import SubPathAligner

    src = Path(src)
    if not src.is_file():
        raise DataError("no such augmentation file (augment.file)", file=str(src))
    aligner = SubPathAligner.from_data_root(data_root)
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    key = hashlib.sha1(f"{digest}|{parser}|{aligner.fingerprint()}".encode()).hexdigest()[:16]
    out = cache_dir() / "generated" / f"{src.stem}_fgr2r_{parser}_{key}.json"
    if out.exists():
        return out
    from fgr2r.text.chunker import chunk_instructions

    items = read_items(src)
    log(f"augmentation: chunking and aligning {sum(len(i.get('instructions', [])) for i in items)} "
        f"instructions of {src} into {out}")
    fine = chunk_and_align(items, str(src), lambda texts: chunk_instructions(texts, parser), aligner)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(fine))
    os.replace(tmp, out)
    return out


def load_augmented_episodes(file: str | os.PathLike, data_root: str | os.PathLike, graph: NavGraph,
                            subinstr: bool, log: Callable = print) -> list[Episode]:
    """The augmented episodes of ``file`` (R2R format); with ``subinstr`` their sub-instructions
    and sub-paths from the chunker and aligner (single-viewpoint ones merged, as in training)."""
    if not subinstr:
        return load_r2r("augment", data_root, graph, file=file)
    fine = fine_grained_file(file, data_root, log=log)
    return load_fgr2r("augment", data_root, graph, file=fine, merge_single_viewpoint=True, require_fine_grained=True)



def episodes_from_items(items: list[dict], file: str, graph: NavGraph, subinstr: bool,
                        chunk_fn: Callable[[list[str]], list] | None = None, aligner=None) -> list[Episode]:
    """R2R-format ``items`` in memory (e.g. instructions a speaker just generated) -> episodes,
    with chunked sub-instructions and aligned sub-paths (single-viewpoint ones merged) when
    ``subinstr``."""
    from fgr2r.data.episodes import attach_fine_grained, merge_single_viewpoint_sub_paths, parse_items

    if not subinstr:
        return parse_items(items, file, graph)
    fine = chunk_and_align(items, file, chunk_fn, aligner)
    episodes = attach_fine_grained(parse_items(fine, file, graph), fine, file)
    return [merge_single_viewpoint_sub_paths(ep) for ep in episodes]
