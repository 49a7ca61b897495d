"""Per-episode records of an evaluation: ``episodes_<split>.csv`` beside ``metrics_<split>.json``.

One line per episode, in the split's order: ``instr_id,sr,ndtw,spl,ne,pl[,shifts]``, with ``sr``
0 or 1, ``ndtw`` and ``spl`` fractions to four decimals, ``ne`` and ``pl`` metres to three, and
``shifts`` (agents with the sub-instruction module only) the number of steps at which the module
predicted a shift (each moves the pointer, except under ``oracle_shift``, where the ground truth
moves it). About 30 bytes an episode (70 KB for val unseen's 2,349), small enough to keep
with a run's records, so that two evaluations can be compared episode by episode (paired) without
their trajectories. Four decimals put a split's mean within 0.005 points of the unrounded one.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgr2r.atomic import write_text
from fgr2r.errors import DataError, os_error

COLUMNS = ("instr_id", "sr", "ndtw", "spl", "ne", "pl")  # then "shifts" for an agent with the module
DECIMALS = {"ndtw": 4, "spl": 4, "ne": 3, "pl": 3}


def episodes_file(split: str) -> str:
    return f"episodes_{split}.csv"


@dataclass(frozen=True)
class EpisodeRecords:
    """One evaluation's outcomes by episode: ``ids`` (E,) in the file's order and ``values``
    {column: (E,) float} for ``sr``, ``ndtw``, ``spl``, ``ne``, ``pl`` (and ``shifts`` when kept)."""

    file: str
    ids: tuple[str, ...]
    values: dict[str, np.ndarray]


def format_episodes(per_episode: Mapping[str, Mapping[str, float]], shifts: Mapping[str, int] | None = None) -> str:
    """The CSV text of ``per_episode`` ({instr_id: metrics}, in order) and, when given, each
    episode's ``shifts``."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(COLUMNS + (("shifts",) if shifts else ()))
    for iid, m in per_episode.items():
        row = [iid, int(m["sr"] > 0.5)] + [f"{float(m[c]):.{DECIMALS[c]}f}" for c in COLUMNS[2:]]
        writer.writerow(row + ([int(shifts[iid])] if shifts else []))
    return out.getvalue()


def write_episodes(path: str | os.PathLike, per_episode: Mapping[str, Mapping[str, float]],
                   shifts: Mapping[str, int] | None = None) -> Path:
    return write_text(path, format_episodes(per_episode, shifts))


def read_episodes(path: str | os.PathLike) -> EpisodeRecords:
    """Parse an ``episodes_<split>.csv``; anything else than the format above (a missing column,
    a repeated ``instr_id``, a value that is not a finite number, ``sr`` other than 0 or 1, a
    negative count) is one :class:`DataError` naming the file, the line and the field."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise DataError(f"not UTF-8 text ({exc.reason})", file=str(path)) from None
    except OSError as exc:
        raise os_error(exc, path) from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise DataError("empty file: expected a header line " + ",".join(COLUMNS), file=str(path))
    head = tuple(rows[0])
    if head not in (COLUMNS, COLUMNS + ("shifts",)):
        raise DataError(f"expected the header {','.join(COLUMNS)}[,shifts], found {','.join(head)}", file=str(path))
    ids, seen, values = [], set(), {c: [] for c in head[1:]}
    for number, row in enumerate(rows[1:], 2):
        if not row:
            continue
        if len(row) != len(head):
            raise DataError(f"expected {len(head)} fields, found {len(row)}", file=str(path), item=f"line {number}")
        iid = row[0]
        if iid in seen:
            raise DataError("instr_id appears more than once", file=str(path), item=f"line {number}", field="instr_id")
        seen.add(iid)
        ids.append(iid)
        for column, cell in zip(head[1:], row[1:]):
            try:
                value = float(cell)
            except ValueError:
                value = math.nan
            if not math.isfinite(value) or value < 0 or (column in ("sr", "shifts") and value != int(value)) \
                    or (column == "sr" and value > 1):
                want = {"sr": "0 or 1", "shifts": "a count"}.get(column, "a finite number >= 0")
                raise DataError(f"{cell!r} is not {want}", file=str(path), item=f"line {number}", field=column)
            values[column].append(value)
    if not ids:
        raise DataError("no episodes after the header", file=str(path))
    return EpisodeRecords(str(path), tuple(ids), {c: np.array(v, dtype=float) for c, v in values.items()})
