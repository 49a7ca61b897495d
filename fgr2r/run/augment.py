"""Augmentation data for training: speaker-generated instructions for sampled paths.

The Speaker-Follower schedule (``tasks/R2R/train.py`` and its README): the follower first trains on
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
import os
from collections.abc import Callable
from pathlib import Path

from fgr2r.data.episodes import Episode, load_fgr2r, load_r2r
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.paths import cache_dir


def fine_grained_file(src: str | os.PathLike, data_root: str | os.PathLike, parser: str = "spacy",
                      log: Callable = print) -> Path:
    """The FGR2R version of the R2R-format file ``src`` (chunker + aligner), cached."""
    from fgr2r.data.aligner import SubPathAligner, make_generated_train

    src = Path(src)
    if not src.is_file():
        raise DataError("no such augmentation file (augment.file)", file=str(src))
    aligner = SubPathAligner.from_data_root(data_root)
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    key = hashlib.sha1(f"{digest}|{parser}|{aligner.fingerprint()}".encode()).hexdigest()[:16]
    out = cache_dir() / "generated" / f"{src.stem}_fgr2r_{parser}_{key}.json"
    return make_generated_train(data_root, out_path=out, parser=parser, aligner=aligner, log=log, src=src)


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
    from fgr2r.data.aligner import chunk_and_align
    from fgr2r.data.episodes import (
        attach_fine_grained,
        merge_single_viewpoint_sub_paths,
        parse_items,
    )

    if not subinstr:
        return parse_items(items, file, graph)
    fine = chunk_and_align(items, file, chunk_fn, aligner)
    episodes = attach_fine_grained(parse_items(fine, file, graph), fine, file)
    return [merge_single_viewpoint_sub_paths(ep) for ep in episodes]
