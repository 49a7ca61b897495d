"""Fine-grained R4R (FGR4R): R4R joins of FGR2R items, with sub-instructions and sub-paths.

An R4R path joins a first and a second R2R path of one scan through a connector, the shortest
path from the first's goal g to the second's start s (:mod:`fgr2r.data.r4r`). On the joined path
the first's viewpoints keep their indices ``0 .. n1 - 1`` (g is ``n1 - 1``), the connector adds
``c = len(connector) - 1`` viewpoints (its inner ones and s; 0 when g = s), and the second's
viewpoints follow from ``o = n1 - 1 + c`` (s). Instruction ``3i + j`` of the join (the R4R
``instr_id`` convention) is instruction i of the first followed by instruction j of the second;
its sub-instructions are the first's followed by the second's, its sub-paths theirs moved onto
the joined path (the second's by ``o``). No sub-instruction describes the connector's edges, so
a rule gives them to one:

- ``paper`` (Hong et al. 2020, appendix): the second's first sub-instruction starts at g, so it
  covers the connector; the instruction text is R4R's (the two texts concatenated).
- ``proposed`` (the rule the paper suggests and leaves to future work): when the first's final
  sub-instruction describes stopping (:func:`describes_stopping`) and is not its only one, it is
  dropped, and the sub-instruction before it is extended to g; when the connector has at least
  one edge it gets its own sub-instruction on ``(g, s) = (n1 - 1, o)``, written by a speaker
  (:func:`fgr2r.run.speaker_io.speaker_describer`) or, without one, from the connector's geometry
  (:func:`geometry_description`). The instruction text is rewritten to match: the first's tokens
  before the dropped span, the connector's text, then the second's text.

Items keep R4R's fields and add FGR2R's ``new_instructions`` (a Python-literal string) and
``chunk_view`` (1-based pairs), plus ``fgr4r_rule`` and ``connector_view`` (the 1-based
``[g, s]`` pair). Only annotated instructions are joined (val_seen path 757 has 4 instructions
and 3 annotations: its 4th is left out), so every instruction has sub-instructions. Every
written item passes the FGR2R checks (:func:`fgr2r.data.episodes.attach_fine_grained`: sub-paths
in range, consecutive, covering the path, one per sub-instruction).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fgr2r.data.aligner import AROUND, wrap_angle
from fgr2r.data.episodes import (
    SubPath,
    attach_fine_grained,
    check_sub_paths,
    parse_items,
    parse_new_instructions,
    to_chunk_view,
)
from fgr2r.data.graph import NavGraph
from fgr2r.data.r4r import FGR4R_VERSION, R4R_DISTANCE_THRESHOLD, generate_r4r
from fgr2r.errors import DataError
from fgr2r.text.spans import sub_instruction_spans
from fgr2r.text.tokenizer import tokenize

FGR4R_RULES = ("paper", "proposed")
# (2: a connector's words say "meters" beyond one metre, as its text does)

# "Describes stopping": after any leading connectives, the sub-instruction's first word is one of
# these lemmas. In FGR2R val_unseen 576 final sub-instructions start with "stop", 400 with "wait",
# 19 with "stand", and most of the 848 that start with "and" go on with one of them; a final
# sub-instruction that starts with a movement ("turn left and wait by the couch", "walk past the
# table and stop") is kept, since dropping it would drop the movement too.
STOP_LEMMAS = frozenset({"stop", "wait", "stand", "halt", "remain", "pause"})
LEADING_WORDS = frozenset({"and", "then", "now", "finally", "please", "just", "you", "will", "should", "must",
                           "can", "to"})
STRAIGHT = np.deg2rad(30.0)  # a turn smaller than this reads "walk forward"


def describes_stopping(words: Sequence[str]) -> bool:
    """Whether a sub-instruction (lemmatised words) describes stopping: its first word after
    :data:`LEADING_WORDS` is in :data:`STOP_LEMMAS`. ``and then wait there`` -> True;
    ``turn left and stop`` -> False."""
    for w in words:
        if w not in LEADING_WORDS:
            return w in STOP_LEMMAS
    return False


@dataclass(frozen=True)
class Connector:
    """The stretch of a join between the first path's goal and the second path's start.

    ``path``: viewpoint ids from the first's goal to the second's start, both included (one
    viewpoint when they coincide); ``heading``: radians (from +y, clockwise), the heading on
    arrival at the first's goal (along its last edge; the first's start heading when it has one
    viewpoint)."""

    scan: str
    path: tuple[str, ...]
    heading: float

    @property
    def edges(self) -> int:
        return len(self.path) - 1


@dataclass(frozen=True)
class ConnectorText:
    """A connector's description: ``text`` goes into the instruction, ``words`` (lower-cased, no
    punctuation) is its sub-instruction."""

    text: str
    words: tuple[str, ...]


Describer = Callable[[Sequence[Connector]], list[ConnectorText]]


def geometry_description(graph: NavGraph, connector: Connector) -> ConnectorText:
    """A plain description from the connector's first turn and its length: "walk forward",
    "turn left/right" (from 30 degrees) or "turn around" (from 135 degrees, the aligner's
    :data:`~fgr2r.data.aligner.AROUND`), then "and walk N meters" with N the length in whole metres
    (at least 1). Left is anticlockwise (the heading decreases)."""
    if connector.edges < 1:
        raise ValueError("a connector without edges has nothing to describe")
    idx = graph.indices(connector.scan, connector.path)
    turn = float(wrap_angle(np.asarray(graph.heading(idx[0], idx[1]) - connector.heading)))
    metres = max(1, round(float(np.sum(graph.edge_length(idx[:-1], idx[1:])))))
    unit = "meter" if metres == 1 else "meters"
    if abs(turn) < STRAIGHT:
        text, words = f"walk forward {metres} {unit}.", ["walk", "forward", str(metres), unit]
    else:
        side = "around" if abs(turn) >= AROUND else ("right" if turn > 0 else "left")
        text = f"turn {side} and walk {metres} {unit}."
        words = ["turn", side, "and", "walk", str(metres), unit]
    return ConnectorText(text, tuple(words))


def geometry_describer(graph: NavGraph) -> Describer:
    return lambda connectors: [geometry_description(graph, c) for c in connectors]


@dataclass(frozen=True)
class JoinedSubs:
    """One joined instruction's sub-instructions and 0-based inclusive sub-paths on the joined
    path; ``dropped_stop``: the first's final (stopping) sub-instruction was dropped."""

    sub_instructions: tuple[tuple[str, ...], ...]
    sub_paths: tuple[SubPath, ...]
    dropped_stop: bool = False


def join_sub_instructions(first_words: Sequence[Sequence[str]], first_paths: Sequence[SubPath],
                          second_words: Sequence[Sequence[str]], second_paths: Sequence[SubPath],
                          first_len: int, connector_edges: int, rule: str,
                          connector_words: Sequence[str] | None = None) -> JoinedSubs:
    """Join one instruction pair's sub-instructions (see the module docstring).

    ``first_paths`` index the first path (``first_len`` viewpoints), ``second_paths`` the second;
    ``connector_words`` (rule ``proposed``, a connector with edges) is the connector's
    sub-instruction."""
    if rule not in FGR4R_RULES:
        raise ValueError(f"unknown FGR4R rule '{rule}'; known: {', '.join(FGR4R_RULES)}")
    goal = first_len - 1
    offset = goal + connector_edges  # the second's start on the joined path
    words = [tuple(w) for w in first_words]
    paths = [tuple(p) for p in first_paths]
    second = [(s + offset, e + offset) for s, e in second_paths]
    dropped = False
    if rule == "paper":
        second[0] = (goal, second[0][1])
    else:
        if len(words) > 1 and describes_stopping(words[-1]):
            words, paths, dropped = words[:-1], paths[:-1], True
            paths[-1] = (paths[-1][0], goal)
        if connector_edges > 0:
            if not connector_words:
                raise ValueError("the proposed rule needs the connector's words for a connector with edges")
            words.append(tuple(connector_words))
            paths.append((goal, offset))
    words += [tuple(w) for w in second_words]
    paths += second
    return JoinedSubs(tuple(words), tuple(paths), dropped)


def text_before_final(text: str, words: Sequence[Sequence[str]]) -> str:
    """``text`` without the span of its final sub-instruction: its tokens before that span,
    space-separated (which the R2R tokeniser splits back the same)."""
    tokens = tokenize(text)
    return " ".join(tokens[:sub_instruction_spans(words, tokens)[-1][0]])


def joined_text(first_text: str, second_text: str, connector: ConnectorText | None) -> str:
    """The proposed rule's instruction: the first's text (:func:`text_before_final` when its
    stop was dropped), the connector's text, the second's text, space-separated."""
    parts = [first_text, connector.text if connector is not None else "", second_text]
    return " ".join(p.strip() for p in parts if p.strip())


@dataclass
class FGR4RStats:
    """Counts of one generated split; means per instruction or per path."""

    rule: str
    paths: int = 0
    instructions: int = 0
    sub_instructions: int = 0
    connector_edges: list[int] = field(default_factory=list)  # per path
    connectors_assigned: int = 0  # paper: instructions whose second's first sub-instruction took connector edges
    stops_dropped: int = 0  # proposed: instructions whose first's final (stopping) sub-instruction was dropped
    connector_sub_instructions: int = 0  # proposed: instructions with a connector sub-instruction

    def as_dict(self) -> dict:
        edges = np.asarray(self.connector_edges or [0])
        n = max(self.instructions, 1)
        hist = {str(k): int(np.sum(edges == k)) for k in range(3)}
        hist["3+"] = int(np.sum(edges >= 3))
        out = asdict(self)
        del out["connector_edges"]
        return {**out, "sub_instructions_per_instruction": self.sub_instructions / n,
                "connector_viewpoints_per_path": float(edges.mean()) if self.connector_edges else 0.0,
                "connector_viewpoints_histogram": hist,
                "connectors_assigned_fraction": self.connectors_assigned / n,
                "stops_dropped_fraction": self.stops_dropped / n,
                "connector_sub_instructions_fraction": self.connector_sub_instructions / n}

    def summary(self) -> str:
        d = self.as_dict()
        hist = ", ".join(f"{k}: {v}" for k, v in d["connector_viewpoints_histogram"].items())
        lines = [(f"FGR4R ({self.rule} rule): {self.paths} paths, {self.instructions} instructions, "
                  f"{d['sub_instructions_per_instruction']:.2f} sub-instructions per instruction, "
                  f"{d['connector_viewpoints_per_path']:.2f} connector viewpoints per path ({hist})")]
        if self.rule == "paper":
            lines.append(f"connector viewpoints given to the second's first sub-instruction: {self.connectors_assigned} "
                         f"instructions ({d['connectors_assigned_fraction']:.1%})")
        else:
            lines.append(f"final stopping sub-instruction dropped: {self.stops_dropped} instructions "
                         f"({d['stops_dropped_fraction']:.1%}); connector sub-instruction added: "
                         f"{self.connector_sub_instructions} ({d['connector_sub_instructions_fraction']:.1%})")
        return "\n".join(lines)


def _annotated(items: Sequence[dict], file: str) -> list[dict]:
    """FGR2R items with their instructions cut to the annotated ones and the annotations parsed
    and checked: ``_subs`` (per instruction, sub-instructions of words), ``_paths`` (0-based)."""
    out = []
    for item in items:
        name = str(item.get("path_id"))
        if "new_instructions" not in item or "chunk_view" not in item:
            raise DataError("missing key (FGR4R needs sub-instructions and sub-paths)", file=file, item=name,
                            field="new_instructions" if "new_instructions" not in item else "chunk_view")
        subs = parse_new_instructions(item["new_instructions"], file, name)
        views = item["chunk_view"]
        if not isinstance(views, list):
            raise DataError("expected a list per instruction", file=file, item=name, field="chunk_view")
        k = min(len(item["instructions"]), len(subs), len(views))
        paths = [check_sub_paths(views[j], len(item["path"]), file, f"{name} instruction {j}") for j in range(k)]
        out.append({**item, "instructions": item["instructions"][:k], "_subs": subs[:k], "_paths": paths})
    return out


def arrival_heading(graph: NavGraph, scan: str, path: Sequence[str], start_heading: float) -> float:
    """Heading in radians on arrival at the path's last viewpoint (its last edge's; the start
    heading for a one-viewpoint path)."""
    if len(path) < 2 or path[-2] == path[-1]:
        return float(start_heading)
    return float(graph.heading(graph.index(scan, path[-2]), graph.index(scan, path[-1])))


def generate_fgr4r(items: Sequence[dict], graph: NavGraph, rule: str = "paper", describe: Describer | None = None,
                   distance_threshold: float = R4R_DISTANCE_THRESHOLD,
                   file: str = "<FGR2R items>") -> tuple[list[dict], FGR4RStats]:
    """FGR2R-format ``items`` (validated here: ``parse_items`` first) -> FGR4R items and their counts.

    ``describe`` writes the connectors' sub-instructions for rule ``proposed`` (default:
    :func:`geometry_describer`). Every output item is checked with the FGR2R loader's checks."""
    if rule not in FGR4R_RULES:
        raise ValueError(f"unknown FGR4R rule '{rule}'; known: {', '.join(FGR4R_RULES)}")
    parse_items(list(items), file, graph)
    source = {item["path_id"]: item for item in _annotated(items, file)}
    joined = generate_r4r(list(source.values()), graph, distance_threshold)
    connectors = []
    for item in joined:
        first, second = source[item["first_path_id"]], source[item["second_path_id"]]
        n1, n2 = len(first["path"]), len(second["path"])
        path = item["path"][n1 - 1: len(item["path"]) - n2 + 1]
        connectors.append(Connector(item["scan"], tuple(path), arrival_heading(graph, first["scan"], first["path"],
                                                                                first["heading"])))
    texts: list[ConnectorText | None] = [None] * len(joined)
    if rule == "proposed":
        todo = [k for k, c in enumerate(connectors) if c.edges > 0]
        describe = describe or geometry_describer(graph)
        for k, text in zip(todo, describe([connectors[k] for k in todo])):
            texts[k] = text
    stats = FGR4RStats(rule)
    before_stop: dict[tuple[int, int], str] = {}  # a first instruction is the first of many joins
    out = []
    for item, conn, ctext in zip(joined, connectors, texts):
        first, second = source[item["first_path_id"]], source[item["second_path_id"]]
        n1 = len(first["path"])
        instructions, subs, views = [], [], []
        for i, a in enumerate(first["instructions"]):
            for j, b in enumerate(second["instructions"]):
                sub = join_sub_instructions(first["_subs"][i], first["_paths"][i], second["_subs"][j],
                                            second["_paths"][j], n1, conn.edges, rule,
                                            ctext.words if ctext is not None else None)
                if rule == "paper":
                    instructions.append(a + b)
                else:
                    if sub.dropped_stop and (first["path_id"], i) not in before_stop:
                        before_stop[first["path_id"], i] = text_before_final(a, first["_subs"][i])
                    head = before_stop[first["path_id"], i] if sub.dropped_stop else a
                    instructions.append(joined_text(head, b, ctext))
                subs.append([list(w) for w in sub.sub_instructions])
                views.append(to_chunk_view(sub.sub_paths))
                stats.sub_instructions += len(sub.sub_paths)
                stats.stops_dropped += sub.dropped_stop
                stats.connector_sub_instructions += ctext is not None
                stats.connectors_assigned += rule == "paper" and conn.edges > 0
        stats.paths += 1
        stats.instructions += len(instructions)
        stats.connector_edges.append(conn.edges)
        goal = n1 - 1
        out.append({**item, "instructions": instructions, "new_instructions": str(subs), "chunk_view": views,
                    "fgr4r_rule": rule, "connector_view": [goal + 1, goal + conn.edges + 1]})
    validate_fgr4r(out, graph, "<generated FGR4R>")
    return out, stats


def validate_fgr4r(items: list[dict], graph: NavGraph, file: str) -> None:
    """The FGR2R loader's checks on every item, and every instruction fine-grained."""
    episodes = attach_fine_grained(parse_items(items, file, graph), items, file)
    for ep in episodes:
        if not ep.has_sub_instructions:
            raise DataError("instruction without sub-instructions", file=file, item=ep.instr_id,
                            field="new_instructions")
        if len(tokenize(ep.instruction)) < len(ep.sub_instructions):
            raise DataError(f"{len(ep.sub_instructions)} sub-instructions for fewer tokens", file=file,
                            item=ep.instr_id, field="instructions")


def fgr4r_file(split: str, rule: str = "paper", root=None) -> Path:
    """Where ``python -m fgr2r.r4r --fine-grained`` writes by default and the loaders look:
    ``FGR4R/FGR4R_<split>.json`` (paper rule), ``FGR4R/FGR4R_<split>_proposed.json``."""
    from fgr2r.data.episodes import split_file

    base = split_file("fgr4r", split, root)
    return base if rule == "paper" else base.with_name(f"{base.stem}_{rule}.json")


def cached_r4r_file(source: str | Path, split: str, *, fine_grained: bool, rule: str = "paper",
                    speaker: str | None = None, speaker_describer: Callable[[str], Describer] | None = None,
                    distance_threshold: float = R4R_DISTANCE_THRESHOLD,
                    graph: NavGraph | None = None, root=None, log: Callable = print) -> Path:
    """R4R (or with ``fine_grained`` FGR4R) of the R2R- (FGR2R-) format ``source`` in the cache,
    generated on first use: keyed by the source's sha256, the rule, the speaker's sha256, the
    threshold and :data:`FGR4R_VERSION`. The data root is never written (it may be shared).

    With a ``speaker`` checkpoint, ``speaker_describer(speaker)`` builds the connector describer
    (:func:`fgr2r.run.speaker_io.speaker_describer`, passed in by the caller: the data layer does
    not load models), only when the file is generated."""
    if fine_grained and speaker and speaker_describer is None:
        raise ValueError("cached_r4r_file: a speaker checkpoint needs speaker_describer to write its descriptions")
    from fgr2r.data.r4r import r4r_settings, write_r4r
    from fgr2r.paths import cache_dir, file_sha256

    parts = [file_sha256(source), str(distance_threshold), str(FGR4R_VERSION)]
    if fine_grained:
        parts += [rule, file_sha256(speaker) if speaker else "geometry"]
    key = hashlib.sha1("|".join(parts).encode()).hexdigest()[:16]
    name = f"FGR4R_{split}_{rule}" if fine_grained else f"R4R_{split}"
    out = cache_dir() / "r4r" / f"{name}_{key}.json"
    if out.exists():
        return out
    from fgr2r.data.episodes import read_items

    items = read_items(source)
    if graph is None:
        graph = NavGraph.load(root, sorted({i["scan"] for i in items if isinstance(i, dict) and "scan" in i}))
    log(f"{'FGR4R' if fine_grained else 'R4R'} {split}: joining the paths of {source} into {out}")
    if fine_grained:
        describe = speaker_describer(speaker) if speaker else None
        joined, stats = generate_fgr4r(items, graph, rule, describe, distance_threshold, str(source))
        log(stats.summary())
        out.parent.mkdir(parents=True, exist_ok=True)
        (out.parent / f"{out.stem}.stats.json").write_text(json.dumps(stats.as_dict(), indent=2))
    else:
        parse_items(items, str(source), graph)
        joined = generate_r4r(items, graph, distance_threshold)
    settings = r4r_settings(distance_threshold, fine_grained, rule, file_sha256(speaker) if speaker else None)
    return write_r4r(joined, out, settings)
