"""A tiny template language for instruction phrases, and the lemmatiser that matches it.

A template is plain text with three constructs::

    (a|b|c)     one alternative, uniformly at random (an alternative may be empty: "(|slowly )")
    [x]         optional: kept with probability 1/2
    {slot}      a value from the slot table; a list value is a choice of synonyms

A template whose *required* slots (those outside ``[...]``) are all available can be rendered;
an optional part or alternative naming a missing slot is simply never chosen. So one table of
templates per phrase kind serves every path, and optional details appear only where the path
has them (``"walk past the {obj}[ on your {side}]"``).

Every word the templates can produce is either its own lemma or has its lemma in
:data:`LEMMAS`, and every lemma there is a prefix of its word (``stairs`` -> ``stair``), so
the lower-cased, punctuation-free lemma sequence of a sub-instruction aligns monotonically,
word for word, with the tokens of the raw instruction.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from functools import cache

import numpy as np

# inflected word -> lemma; each lemma is a prefix of its word (see the module docstring)
LEMMAS = {
    "stairs": "stair", "steps": "step", "cabinets": "cabinet", "chairs": "chair",
    "doors": "door", "towels": "towel", "pillows": "pillow", "windows": "window",
    "rooms": "room", "cushions": "cushion", "stools": "stool", "counters": "counter",
    "entering": "enter", "reaching": "reach", "passing": "pass", "going": "go",
    "walking": "walk", "heading": "head", "turning": "turn",
}

_WORD = re.compile(r"[a-z]+")


def tokenize(text: str) -> list[str]:
    """Lower-cased words of a raw instruction (punctuation and case dropped)."""
    return _WORD.findall(text.lower())


def lemma(word: str) -> str:
    return LEMMAS.get(word, word)


def lemmatize(text: str) -> list[str]:
    """The FGR2R form of a phrase: lower-cased lemmas, no punctuation."""
    return [lemma(w) for w in tokenize(text)]


# ----------------------------------------------------------------------------------- parsing
# A parsed template is a tuple of nodes: str (text), ("slot", name), ("alt", (seq, ...)),
# ("opt", seq).

def _parse_seq(s: str, i: int, stops: str):
    seq: list = []
    buf = ""
    while i < len(s) and s[i] not in stops:
        c = s[i]
        if c in "([{":
            if buf:
                seq.append(buf)
                buf = ""
            if c == "(":
                alts = []
                while True:
                    part, i = _parse_seq(s, i + 1, "|)")
                    alts.append(part)
                    if i >= len(s):
                        raise ValueError(f"unclosed '(' in template {s!r}")
                    if s[i] == ")":
                        break
                seq.append(("alt", tuple(alts)))
                i += 1
            elif c == "[":
                part, i = _parse_seq(s, i + 1, "]")
                if i >= len(s):
                    raise ValueError(f"unclosed '[' in template {s!r}")
                seq.append(("opt", part))
                i += 1
            else:
                j = s.index("}", i)
                seq.append(("slot", s[i + 1:j]))
                i = j + 1
        else:
            buf += c
            i += 1
    if buf:
        seq.append(buf)
    return tuple(seq), i


@cache
def parse(template: str) -> tuple:
    seq, i = _parse_seq(template, 0, "")
    if i != len(template):
        raise ValueError(f"unbalanced template {template!r}")
    return seq


def _available(seq: tuple, slots: Mapping) -> bool:
    for node in seq:
        if isinstance(node, str):
            continue
        kind, arg = node
        if kind == "slot" and slots.get(arg) in (None, "", []):
            return False
        if kind == "alt" and not any(_available(a, slots) for a in arg):
            return False
    return True


def _render(seq: tuple, slots: Mapping, rng: np.random.Generator, out: list[str]) -> None:
    for node in seq:
        if isinstance(node, str):
            out.append(node)
            continue
        kind, arg = node
        if kind == "slot":
            value = slots[arg]
            out.append(pick(rng, value) if isinstance(value, (list, tuple)) else str(value))
        elif kind == "alt":
            ok = [a for a in arg if _available(a, slots)]
            _render(pick(rng, ok), slots, rng, out)
        elif kind == "opt" and _available(arg, slots) and rng.random() < 0.5:
            _render(arg, slots, rng, out)


def pick(rng: np.random.Generator, options: Sequence):
    """One element of ``options``, uniformly (``rng.integers``, so it is reproducible)."""
    return options[int(rng.integers(len(options)))]


@cache
def _can_render(template: str, present: frozenset) -> bool:
    return _available(parse(template), dict.fromkeys(present, True))


def can_render(template: str, slots: Mapping) -> bool:
    """Whether the required slots of ``template`` are all available in ``slots``."""
    return _can_render(template, frozenset(k for k, v in slots.items() if v not in (None, "", [])))


def render(template: str, slots: Mapping, rng: np.random.Generator) -> str:
    """Render one template (its required slots must be available)."""
    out: list[str] = []
    _render(parse(template), slots, rng, out)
    return " ".join("".join(out).split())


def render_one(templates: Sequence[str], slots: Mapping, rng: np.random.Generator) -> str:
    """Render one of the ``templates`` that can be rendered with ``slots``, chosen uniformly."""
    ok = [t for t in templates if can_render(t, slots)]
    if not ok:
        raise ValueError(f"no template renders with slots {sorted(k for k, v in slots.items() if v)}: "
                         f"{list(templates)[:3]}...")
    return render(pick(rng, ok), slots, rng)
