"""Episodes of R2R, FGR2R and R4R as small dataclasses, loaded and validated against the graph.

One :class:`Episode` per instruction. ``instr_id = f"{path_id}_{k}"`` with k the instruction's
position in the item (0..2 for R2R, 0..8 for R4R).

FGR2R adds, per instruction, ``sub_instructions`` (lists of lower-cased lemmatised words, from
the released ``new_instructions``) and ``sub_paths`` (from ``chunk_view``). Internally
``sub_paths`` are **0-based inclusive** ``(start, end)`` indices into ``path`` (the released
1-based pairs minus one); :func:`to_chunk_view` converts back. Consecutive sub-paths share their
boundary viewpoint; ``(k, k)`` is a single-viewpoint sub-instruction (a turn or a stop).

Items with fewer annotations than instructions (val_seen path 757: 4 instructions, 3
annotations): annotation k belongs to instruction k, and an instruction beyond the annotations
becomes a plain R2R episode (``sub_instructions is None``), so the split still holds every
instruction the official evaluator scores. ``load_fgr2r(..., require_fine_grained=True)`` drops
such episodes instead (training with the module needs sub-instructions).
"""

from __future__ import annotations

import ast
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError, read_json
from fgr2r.paths import data_root
from fgr2r.text.chunker import has_word

SPLITS = ("train", "val_seen", "val_unseen", "test")
SubPath = tuple[int, int]


@dataclass(frozen=True)
class Episode:
    """One instruction with its path.

    ``path`` holds viewpoint ids, start first, goal last; for the test split only the start.
    ``heading`` is the start heading in radians (MatterSim convention: from +y, clockwise);
    the start elevation is always 0. ``distance`` is the released path length in metres.
    """

    instr_id: str
    path_id: int
    scan: str
    path: tuple[str, ...]
    heading: float
    instruction: str
    distance: float | None = None
    sub_instructions: tuple[tuple[str, ...], ...] | None = None
    sub_paths: tuple[SubPath, ...] | None = None

    @property
    def start(self) -> str:
        return self.path[0]

    @property
    def goal(self) -> str | None:
        """The goal viewpoint, None on the test split (which has only the start)."""
        return self.path[-1] if len(self.path) > 1 else None

    @property
    def has_sub_instructions(self) -> bool:
        return self.sub_instructions is not None


def split_file(dataset: str, split: str, root: str | os.PathLike | None = None) -> Path:
    """Where a split lives: ``R2R/R2R_<split>.json``, ``FGR2R/FGR2R_<split>.json``, ``R4R/R4R_<split>.json``,
    ``FGR4R/FGR4R_<split>.json`` (:func:`fgr2r.data.fgr4r.fgr4r_file` names the other rule's)."""
    names = {"r2r": "R2R", "fgr2r": "FGR2R", "r4r": "R4R", "fgr4r": "FGR4R"}
    if dataset not in names:
        raise ValueError(f"unknown dataset '{dataset}'; known: {', '.join(names)}")
    return data_root(root) / names[dataset] / f"{names[dataset]}_{split}.json"


def read_items(path: str | os.PathLike) -> list[dict]:
    """The raw items of an R2R-format JSON file, with a clear error when it is malformed."""
    path = Path(path)
    items = read_json(path, missing="no such file (run `python -m fgr2r.download`?)")
    if not isinstance(items, list):
        raise DataError("expected a list of items", file=str(path))
    return items


def _field(item: dict, field: str, kind, file: str, k: int):
    name = str(item.get("path_id", k)) if isinstance(item, dict) else str(k)
    if not isinstance(item, dict) or field not in item:
        raise DataError("missing key", file=file, item=name, field=field)
    value = item[field]
    if kind is not None and not isinstance(value, kind):
        raise DataError(f"expected {getattr(kind, '__name__', kind)}, got {type(value).__name__}",
                        file=file, item=name, field=field)
    return value


def item_instructions(item, file: str, k: int) -> tuple[str, list[str]]:
    """(item name, its instruction texts) of an R2R-format item; every reader of instructions
    uses this check: ``instructions`` is a list of non-empty strings."""
    instructions = _field(item, "instructions", list, file, k)
    name = str(item.get("path_id", k))
    for j, text in enumerate(instructions):
        if not isinstance(text, str) or not text.strip():
            raise DataError(f"instruction {j} is empty", file=file, item=name, field="instructions")
    return name, instructions


def _check_path(path: Sequence[str], scan: str, graph: NavGraph, file: str, item: str) -> None:
    if not graph.has_scan(scan):
        raise DataError(f"unknown scan '{scan}'", file=file, item=item, field="scan")
    prev = None
    for k, vp in enumerate(path):
        try:
            cur = graph.index(scan, vp)
        except DataError:
            raise DataError(f"viewpoint '{vp}' (position {k}) is not in scan {scan}'s graph",
                            file=file, item=item, field="path") from None
        if prev is not None and prev != cur and not graph.are_adjacent(prev, cur):
            raise DataError(f"viewpoints {path[k - 1]} and {vp} (positions {k - 1}, {k}) are not adjacent",
                            file=file, item=item, field="path")
        prev = cur


def parse_items(items: list[dict], file: str, graph: NavGraph | None = None,
                instructions_per_item: int | None = None) -> list[Episode]:
    """R2R-format items -> one :class:`Episode` per instruction, validated against ``graph``.

    ``instructions_per_item`` keeps only the first k instructions of each item (None: all).
    """
    episodes = []
    seen: set[int] = set()
    for k, item in enumerate(items):
        scan = _field(item, "scan", str, file, k)
        path_id = _field(item, "path_id", int, file, k)
        if path_id in seen:
            raise DataError("duplicate path_id", file=file, item=str(path_id), field="path_id")
        seen.add(path_id)
        path = _field(item, "path", list, file, k)
        heading = _field(item, "heading", (int, float), file, k)
        _, instructions = item_instructions(item, file, k)
        if not path:
            raise DataError("empty path", file=file, item=str(path_id), field="path")
        if graph is not None:
            _check_path(path, scan, graph, file, str(path_id))
        if instructions_per_item is not None:
            instructions = instructions[:instructions_per_item]
        for j, text in enumerate(instructions):
            episodes.append(Episode(
                instr_id=f"{path_id}_{j}", path_id=path_id, scan=scan, path=tuple(path),
                heading=float(heading), instruction=text, distance=item.get("distance"),
            ))
    return episodes


def parse_new_instructions(value, file: str, item: str) -> list[list[list[str]]]:
    """The released ``new_instructions`` string -> per instruction, sub-instructions of words.

    It is a Python literal, so ``ast.literal_eval`` (never ``eval``). Every reader of the format
    (training, the aligner, the agreement report) goes through this check: an instruction
    without sub-instructions, an empty sub-instruction or one of punctuation alone is refused."""
    if isinstance(value, str):
        try:
            value = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise DataError("not a Python literal list", file=file, item=item, field="new_instructions") from None
    ok = isinstance(value, list) and all(
        isinstance(sub, list) and all(isinstance(w, list) and all(isinstance(t, str) for t in w) for w in sub)
        for sub in value)
    if not ok:
        raise DataError("expected a list (per instruction) of lists (sub-instructions) of words",
                        file=file, item=item, field="new_instructions")
    for k, subs in enumerate(value):
        if not subs:
            raise DataError(f"instruction {k} has no sub-instructions", file=file, item=item, field="new_instructions")
        for j, words in enumerate(subs):
            if not has_word(words):
                what = "is empty" if not words else f"has no word, only {' '.join(words)!r}"[:120]
                raise DataError(f"instruction {k}: sub-instruction {j} {what}", file=file, item=item,
                                field="new_instructions")
    return value


def check_sub_paths(chunk_view: Sequence[Sequence[int]], path_len: int, file: str, item: str) -> tuple[SubPath, ...]:
    """Validate released 1-based ``chunk_view`` pairs of one instruction -> 0-based sub-paths."""
    pairs = []
    for k, pair in enumerate(chunk_view):
        if not (isinstance(pair, (list, tuple)) and len(pair) == 2 and all(isinstance(x, int) for x in pair)):
            raise DataError(f"sub-path {k} is not a [start, end] pair of integers", file=file, item=item,
                            field="chunk_view")
        s, e = pair
        if not (1 <= s <= e <= path_len):
            raise DataError(f"sub-path {k} {list(pair)} is out of range for a path of {path_len} viewpoints",
                            file=file, item=item, field="chunk_view")
        pairs.append((s - 1, e - 1))
    if not pairs:
        raise DataError("no sub-paths", file=file, item=item, field="chunk_view")
    if pairs[0][0] != 0 or pairs[-1][1] != path_len - 1:
        raise DataError(f"sub-paths {[list(p) for p in chunk_view]} do not cover the path 1..{path_len}",
                        file=file, item=item, field="chunk_view")
    for k in range(1, len(pairs)):
        if pairs[k][0] != pairs[k - 1][1]:
            raise DataError(f"sub-paths {k - 1} and {k} ({list(chunk_view[k - 1])}, {list(chunk_view[k])}) "
                            "do not share their boundary viewpoint", file=file, item=item, field="chunk_view")
    return tuple(pairs)


def to_chunk_view(sub_paths: Sequence[SubPath]) -> list[list[int]]:
    """0-based sub-paths -> the released 1-based ``chunk_view`` pairs."""
    return [[s + 1, e + 1] for s, e in sub_paths]


def attach_fine_grained(episodes: list[Episode], items: list[dict], file: str) -> list[Episode]:
    """Add sub-instructions (``new_instructions``) and sub-paths (``chunk_view``, absent on the
    test split) from the FGR2R ``items`` to their ``episodes``."""
    by_path: dict[int, dict] = {item["path_id"]: item for item in items}
    parsed: dict[int, list] = {}  # once per item, not per instruction (an R4R item has nine)
    out = []
    for ep in episodes:
        item = by_path[ep.path_id]
        name = str(ep.path_id)
        if "new_instructions" not in item:
            raise DataError("missing key", file=file, item=name, field="new_instructions")
        if ep.path_id not in parsed:
            parsed[ep.path_id] = parse_new_instructions(item["new_instructions"], file, name)
        subs = parsed[ep.path_id]
        views = item.get("chunk_view")
        if views is not None and not isinstance(views, list):
            raise DataError("expected a list per instruction", file=file, item=name, field="chunk_view")
        k = int(ep.instr_id.rsplit("_", 1)[1])
        if k >= len(subs) or (views is not None and k >= len(views)):
            out.append(ep)  # fewer annotations than instructions: see the module docstring
            continue
        words = tuple(tuple(w) for w in subs[k])
        sub_paths = None
        if views is not None:
            sub_paths = check_sub_paths(views[k], len(ep.path), file, f"{name} instruction {k}")
            if len(sub_paths) != len(words):
                raise DataError(f"instruction {k} has {len(words)} sub-instructions but {len(sub_paths)} "
                                "sub-paths", file=file, item=name, field="chunk_view")
        out.append(replace(ep, sub_instructions=words, sub_paths=sub_paths))
    return out


def load_r2r(split: str, root: str | os.PathLike | None = None, graph: NavGraph | None = None,
             file: str | os.PathLike | None = None) -> list[Episode]:
    """R2R episodes of a split (``file`` overrides the location under the data root)."""
    path = Path(file) if file is not None else split_file("r2r", split, root)
    return parse_items(read_items(path), str(path), graph)


def load_fgr2r(split: str, root: str | os.PathLike | None = None, graph: NavGraph | None = None,
               file: str | os.PathLike | None = None, merge_single_viewpoint: bool = False,
               require_fine_grained: bool = False) -> list[Episode]:
    """FGR2R episodes of a split, with sub-instructions and sub-paths.

    ``merge_single_viewpoint`` applies the paper's training-time rule (see
    :func:`merge_single_viewpoint_sub_paths`); validation keeps the released format.
    """
    path = Path(file) if file is not None else split_file("fgr2r", split, root)
    items = read_items(path)
    episodes = attach_fine_grained(parse_items(items, str(path), graph), items, str(path))
    if merge_single_viewpoint:
        episodes = [merge_single_viewpoint_sub_paths(ep) for ep in episodes]
    if require_fine_grained:
        episodes = [ep for ep in episodes if ep.has_sub_instructions]
    return episodes


def merge_single_viewpoint_sub_paths(ep: Episode) -> Episode:
    """The paper's training rule: a sub-instruction paired with a single viewpoint is merged
    into the next one (into the previous one when it is the last), words concatenated.

    ``[(0, 2), (2, 2), (2, 4)]`` -> ``[(0, 2), (2, 4)]`` with sub-instructions 1 and 2 joined.
    """
    if ep.sub_paths is None or len(ep.sub_paths) < 2:
        return ep
    words = [list(w) for w in ep.sub_instructions]
    paths = [list(p) for p in ep.sub_paths]
    k = 0
    while k < len(paths) and len(paths) > 1:
        if paths[k][0] != paths[k][1]:
            k += 1
            continue
        if k + 1 < len(paths):  # into the next: it starts where this one stands
            words[k + 1] = words[k] + words[k + 1]
            paths[k + 1][0] = paths[k][0]
        else:  # the last one: into the previous
            words[k - 1] = words[k - 1] + words[k]
            paths[k - 1][1] = paths[k][1]
        del words[k], paths[k]
    return replace(ep, sub_instructions=tuple(tuple(w) for w in words), sub_paths=tuple(tuple(p) for p in paths))


def load_episodes(dataset: str, split: str, root: str | os.PathLike | None = None,
                  graph: NavGraph | None = None, **kwargs) -> list[Episode]:
    """Dispatch on ``dataset`` in ``r2r | fgr2r | r4r | fgr4r`` (FGR4R reads like FGR2R; ``file``
    picks the proposed rule's file)."""
    if dataset == "r2r":
        return load_r2r(split, root, graph, **kwargs)
    if dataset == "fgr2r":
        return load_fgr2r(split, root, graph, **kwargs)
    if dataset == "r4r":
        return load_r2r(split, root, graph, file=kwargs.pop("file", None) or split_file("r4r", split, root))
    if dataset == "fgr4r":
        return load_fgr2r(split, root, graph, file=kwargs.pop("file", None) or split_file("fgr4r", split, root), **kwargs)
    raise ValueError(f"unknown dataset '{dataset}'; known: r2r, fgr2r, r4r, fgr4r")


@dataclass(frozen=True)
class Released:
    """The released sub-instructions of one instruction of an FGR2R file."""

    instr_id: str  # f"{path_id}_{k}"
    text: str  # the R2R instruction
    chunks: list[list[str]]


def load_released(path) -> list[Released]:
    """Every instruction of an FGR2R file that has released ``new_instructions``.

    An item may have fewer chunked instructions than instructions (val_seen path 757): the
    instruction k is paired with ``new_instructions[k]``, and the rest are left out.
    """
    file = str(path)
    out = []
    for k, item in enumerate(read_items(path)):
        name, texts = item_instructions(item, file, k)
        if "new_instructions" not in item:
            raise DataError("missing key", file=file, item=name, field="new_instructions")
        chunks = parse_new_instructions(item["new_instructions"], file, name)
        for j, (text, c) in enumerate(zip(texts, chunks)):
            out.append(Released(f"{name}_{j}", text, c))
    return out
