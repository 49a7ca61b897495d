"""What the sub-path aligner scores: the cues of a sub-instruction, the measures of a candidate
sub-path, and the priors (:mod:`fgr2r.data.aligner` gives the model).

:func:`cue_vector` reads a sub-instruction's lemmatised words against the lexicon;
:func:`geometry_measures` (turns, climb, length from the navigation graph),
:func:`object_measures` (the named objects, from :class:`ObjectIndex`) and
:func:`prior_measures` (the proportional position) measure every candidate (start, end); an
:class:`AlignmentProblem` holds all three for one instruction and scores it under weights.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fgr2r.data.aligner_weights import AlignerWeights


MAX_LEN_BIN = 6  # sub-path edge counts 0..5 one-hot, 6 and more share the last bin
QUARTER = np.pi / 2  # turns are measured in units of 90 degrees
AROUND = np.deg2rad(135.0)  # a turn at least this sharp is "turn around"
MIN_PATH_CLIMB = 0.3  # metres: below this total |dz| a path has no stairs (dz fraction is 0)


# ------------------------------------------------------------------------------------ lexicon
# Words are the lemmatised, lower-cased tokens of FGR2R's ``new_instructions``.
LEFT_WORDS = frozenset({"left"})
RIGHT_WORDS = frozenset({"right"})
AROUND_WORDS = frozenset({"around"})
TURN_WORDS = frozenset({"turn", "make", "take", "veer", "bear", "hang", "head"})
STRAIGHT_WORDS = frozenset({"straight", "forward", "ahead", "continue"})
STAIR_WORDS = frozenset({"stair", "stairs", "staircase", "step", "steps", "stairway", "stairwell",
                         "upstairs", "downstairs", "flight", "climb", "descend"})
UP_WORDS = frozenset({"up", "upstairs", "climb", "top"})
DOWN_WORDS = frozenset({"down", "downstairs", "descend", "bottom"})
STOP_WORDS = frozenset({"stop", "wait", "stand", "halt", "remain"})
EXIT_WORDS = frozenset({"exit", "leave", "out", "outside"})
ENTER_WORDS = frozenset({"enter", "into", "inside"})
PAST_WORDS = frozenset({"past", "pass"})

# Object-name tokens that are not landmarks when they appear in an instruction.
NON_LANDMARK = frozenset([
    "and", "of", "on", "in", "a", "with", "the", "to", "room", "side", "end", "top", "area",
    "wall", "floor", "head", "stand", "set", "large", "small", "other", "back", "exit", "for",
    "man", "case", "hand", "/", "work", "bear", "shape", "row", "cover", "display", "base",
    "center", "edge", "corner", "big", "above", "under", "behind", "beside", "entrance", "hole",
    "round", "circle", "circular", "inside", "outside", "bottom", "foot", "front", "wood",
    "wooden", "glass", "white", "black", "red", "blue", "green", "brown", "grey", "gray",
    "yellow", "double", "open", "light", "tall", "long", "short", "two", "three", "first",
    "second", "one", "stone", "metal", "marble", "square", "tile", "2"])
# Room and synonym words -> object names (or name tokens) that betray them.
CONCEPTS: dict[str, tuple[str, ...]] = {
    "kitchen": ("kitchen", "refrigerator", "oven", "stove", "microwave", "dishwasher", "countertop"),
    "bathroom": ("toilet", "bathtub", "shower", "sink", "towel", "washbasin", "bath"),
    "bedroom": ("bed", "nightstand", "pillow", "dresser", "wardrobe", "headboard"),
    "bed": ("bed", "pillow", "headboard"),
    "dining": ("dining", "chandelier"),
    "living": ("couch", "sofa", "coffee table", "armchair", "tv", "fireplace", "cushion"),
    "lounge": ("couch", "sofa", "armchair"),
    "office": ("desk", "office chair", "monitor", "keyboard", "computer"),
    "laundry": ("washing machine", "dryer", "washer"),
    "closet": ("clothes", "closet", "hanger", "shelf"),
    "stair": ("stair", "step", "railing", "banister", "staircase"),
    "staircase": ("stair", "step", "railing", "banister", "staircase"),
    "couch": ("couch", "sofa"), "sofa": ("couch", "sofa"),
    "tv": ("tv", "television"), "television": ("tv", "television"),
    "fridge": ("refrigerator",), "tub": ("bathtub", "tub"), "bathtub": ("bathtub", "tub"),
    "painting": ("painting", "picture", "art"), "picture": ("painting", "picture", "photo", "art"),
    "plant": ("plant", "flower", "flowerpot"), "chair": ("chair", "armchair", "stool"),
}
MIN_TOKEN_COUNT = 3  # an object-name token names a landmark when it occurs at >= 3 viewpoints

CUES = ("bias", "left", "right", "around", "turn", "straight", "stair", "up", "down", "stop",
        "exit", "enter", "past", "first", "last", "middle", "words")
MEASURES = ("left_start", "right_start", "left_inside", "right_inside", "left_end", "right_end",
            "around_start", "climb", "climb_share", "climb_signed", "climb_next",
            *(f"edges_{k}" for k in range(MAX_LEN_BIN + 1)), "length_share",
            "has_object", "object_end", "object_start", "object_inside", "object_after", "object_before")
PRIORS = ("end_dev_abs", "end_dev_sq", "start_dev_abs", "end_dev")


def cue_vector(words: Sequence[str], i: int, n: int) -> np.ndarray:
    """(len(CUES),) float64 cues of sub-instruction ``i`` of ``n`` (see :data:`CUES`)."""
    ws = set(words)
    return np.array([
        1.0, bool(ws & LEFT_WORDS), bool(ws & RIGHT_WORDS), bool(ws & AROUND_WORDS),
        bool(ws & TURN_WORDS), bool(ws & STRAIGHT_WORDS), bool(ws & STAIR_WORDS),
        bool(ws & UP_WORDS), bool(ws & DOWN_WORDS), bool(ws & STOP_WORDS), bool(ws & EXIT_WORDS),
        bool(ws & ENTER_WORDS), bool(ws & PAST_WORDS), i == 0, i == n - 1, 0 < i < n - 1,
        min(len(words), 20) / 10.0,  # words, in tens, clipped at 20
    ], dtype=np.float64)


# ------------------------------------------------------------------------------------ objects
class ObjectIndex:
    """Per viewpoint, the summed box area (fraction of a 640x480 image, over all 36 views) of
    each normalised object name, read lazily per scan from ``objects/<scan>_objects.json``.

    A scan without an objects file has no objects (its object measures are 0).
    """

    def __init__(self, objects_dir: str | os.PathLike | None):
        self.objects_dir = Path(objects_dir) if objects_dir is not None else None
        self._scans: dict[str, dict[str, dict[str, float]]] = {}
        self._tokens: set[str] | None = None

    @classmethod
    def empty(cls) -> ObjectIndex:
        return cls(None)

    def scan(self, scan: str) -> dict[str, dict[str, float]]:
        """``{viewpoint: {name: area}}`` of one scan."""
        if scan not in self._scans:
            from fgr2r.data.object_features import objects_file, read_objects

            areas: dict[str, dict[str, float]] = {}
            path = objects_file(self.objects_dir, scan) if self.objects_dir is not None else None
            if path is not None and path.exists():
                o = read_objects(path)
                for b in range(len(o.box_obj)):
                    vp_areas = areas.setdefault(o.viewpoints[o.box_vp[b]], {})
                    name = o.names[o.box_obj[b]]
                    vp_areas[name] = vp_areas.get(name, 0.0) + float(o.box_area[b])
            self._scans[scan] = areas
        return self._scans[scan]

    def landmark_tokens(self) -> set[str]:
        """Name tokens occurring at >= MIN_TOKEN_COUNT viewpoints over every objects file."""
        if self._tokens is None:
            from fgr2r.data.object_features import read_objects

            counts: dict[str, int] = {}
            files = sorted(self.objects_dir.glob("*_objects.json")) if self.objects_dir is not None else []
            for f in files:
                o = read_objects(f, names_only=True)
                for name in o.names:
                    for t in name.split():
                        counts[t] = counts.get(t, 0) + 1
            self._tokens = {t for t, c in counts.items() if c >= MIN_TOKEN_COUNT and t not in NON_LANDMARK}
        return self._tokens

    def concept(self, word: str) -> tuple[str, ...] | None:
        """The object names (or name tokens) that ``word`` refers to, None if not a landmark."""
        if word in CONCEPTS:
            return CONCEPTS[word]
        if word in self.landmark_tokens():
            return (word,)
        return None

    def area(self, scan: str, viewpoint: str, names: tuple[str, ...]) -> float:
        """Summed box area at ``viewpoint`` of objects whose name is one of ``names`` or holds
        one of them as a token."""
        total = 0.0
        for name, a in self.scan(scan).get(viewpoint, {}).items():
            tokens = name.split()
            if any(n == name or (" " not in n and n in tokens) for n in names):
                total += a
        return total


# ------------------------------------------------------------------------------------ features
def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles into [-pi, pi)."""
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def path_turns(positions: np.ndarray, start_heading: float | None) -> np.ndarray:
    """(P,) heading change in radians at each viewpoint, clockwise (right) positive: the heading
    of the edge leaving viewpoint k minus the heading arriving at it (the start heading for k = 0;
    no turn when it is None); 0 at the goal."""
    p = len(positions)
    turns = np.zeros(p)
    if p < 2:
        return turns
    d = positions[1:] - positions[:-1]  # (P-1, 3)
    heading = np.mod(np.arctan2(d[:, 0], d[:, 1]), 2 * np.pi)
    flat = np.linalg.norm(d[:, :2], axis=1) < 1e-6
    for k in np.flatnonzero(flat):  # a repeated viewpoint keeps the heading it had
        heading[k] = heading[k - 1] if k > 0 else (start_heading or 0.0)
    before = np.concatenate([[heading[0] if start_heading is None else start_heading], heading[:-1]])
    turns[:-1] = wrap_angle(heading - before)
    return turns


def _range_max(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """max(x[lo:hi]) elementwise for index grids ``lo``, ``hi`` (0 where the range is empty);
    x must be >= 0."""
    p = len(x)
    table = np.zeros((p + 1, p + 1))  # table[a, b] = max x[a:b]
    for a in range(p):
        table[a, a + 1:] = np.maximum.accumulate(x[a:])
    return table[np.clip(lo, 0, p), np.clip(hi, 0, p)] * (hi > lo)


def geometry_measures(positions: np.ndarray, start_heading: float | None) -> np.ndarray:
    """(P, P, n_geometry) measures of every candidate sub-path (s, e) (zero where s > e): the
    first 19 of :data:`MEASURES`."""
    p = len(positions)
    s, e = np.meshgrid(np.arange(p), np.arange(p), indexing="ij")
    turns = path_turns(positions, start_heading)
    right = np.clip(turns, 0, None) / QUARTER
    left = np.clip(-turns, 0, None) / QUARTER
    d = positions[1:] - positions[:-1]
    dz = np.zeros(p)
    dz[:-1] = d[:, 2]  # dz of the edge leaving viewpoint k
    dist = np.zeros(p)
    dist[:-1] = np.linalg.norm(d, axis=1)
    cum = lambda x: np.concatenate([[0.0], np.cumsum(x)])
    c_abs, c_dz, c_dist = cum(np.abs(dz)), cum(dz), cum(dist)
    climb = c_abs[e] - c_abs[s]  # over the edges s..e-1
    total_climb = c_abs[-1]
    last = e == p - 1
    edges = np.minimum(e - s, MAX_LEN_BIN)
    g = [
        left[s], right[s],
        _range_max(left, s + 1, e), _range_max(right, s + 1, e),
        np.where(last, 0.0, left[e]), np.where(last, 0.0, right[e]),
        (np.abs(turns[s]) >= AROUND).astype(float),
        np.clip(climb, 0, 3),
        climb / total_climb if total_climb > MIN_PATH_CLIMB else np.zeros((p, p)),
        np.clip(c_dz[e] - c_dz[s], -3, 3),
        np.where(last, 0.0, np.abs(dz[e])),
        *((edges == k).astype(float) for k in range(MAX_LEN_BIN + 1)),
        (c_dist[e] - c_dist[s]) / c_dist[-1] if c_dist[-1] > 0 else np.zeros((p, p)),
    ]
    return np.stack(g, -1) * (s <= e)[..., None]


N_GEOMETRY = 7 + 4 + (MAX_LEN_BIN + 1) + 1
N_OBJECT = 6


def object_measures(sub_instructions: Sequence[Sequence[str]], scan: str, path: Sequence[str],
                    objects: ObjectIndex) -> np.ndarray:
    """(n, P, P, 6) object measures: has_object, object_end, object_start, object_inside,
    object_after, object_before, averaged over the landmark words of each sub-instruction that
    are visible somewhere on the path."""
    n, p = len(sub_instructions), len(path)
    out = np.zeros((n, p, p, N_OBJECT))
    if objects.objects_dir is None:
        return out
    s, e = np.meshgrid(np.arange(p), np.arange(p), indexing="ij")
    for i, words in enumerate(sub_instructions):
        rows = []
        for w in dict.fromkeys(words):
            names = objects.concept(w)
            if names is None:
                continue
            a = np.array([objects.area(scan, vp, names) for vp in path])
            if a.max() > 0:
                rows.append(a / a.max())
        if not rows:
            continue
        a = np.stack(rows)  # (C, P) in [0, 1]
        peak = a.argmax(1)[:, None, None]  # (C, 1, 1) the viewpoint where it looks biggest
        out[i] = np.stack([np.ones((p, p)), a[:, e].mean(0), a[:, s].mean(0),
                           ((peak >= s) & (peak <= e)).mean(0), (peak > e).mean(0),
                           (peak < s).mean(0)], -1)
    return out * (s <= e)[None, ..., None]


def prior_measures(word_counts: Sequence[int], p: int) -> np.ndarray:
    """(n, P, P, len(PRIORS)) deviation of (s, e) from the proportional split, in viewpoints."""
    wc = np.asarray(word_counts, dtype=np.float64)
    share = np.cumsum(wc) / wc.sum()
    start_share = np.concatenate([[0.0], share[:-1]])
    s, e = np.meshgrid(np.arange(p), np.arange(p), indexing="ij")
    dev_e = e[None] - share[:, None, None] * (p - 1)
    dev_s = s[None] - start_share[:, None, None] * (p - 1)
    return np.stack([np.abs(dev_e), dev_e**2, np.abs(dev_s), dev_e], -1)


@dataclass
class AlignmentProblem:
    """Everything scored for one instruction: n sub-instructions over a path of P viewpoints."""

    cues: np.ndarray  # (n, len(CUES))
    measures: np.ndarray  # (n, P, P, len(MEASURES)); zero where s > e
    priors: np.ndarray  # (n, P, P, len(PRIORS))

    @property
    def shape(self) -> tuple[int, int]:
        return self.cues.shape[0], self.measures.shape[1]

    def scores(self, weights: AlignerWeights) -> np.ndarray:
        """(n, P, P) score of each (sub-instruction, start, end); -inf where s > e."""
        p = self.shape[1]
        proj = self.cues @ weights.cue_measure  # (n, M)
        sc = np.einsum("isem,im->ise", self.measures, proj) + self.priors @ weights.prior
        return np.where(np.triu(np.ones((p, p), dtype=bool))[None], sc, -np.inf)
