"""Run logging: a JSON-lines metrics history and TensorBoard, behind one object that may be a
null object (rank > 0, or TensorBoard off), so training code never asks whether logging is on."""

from __future__ import annotations

import json
import os
from pathlib import Path


class RunLogger:
    """``scalars(step, {"train/loss/action": x, ...})`` goes to ``metrics.jsonl`` and TensorBoard.
    ``purge_step`` (a resumed run: its checkpoint's iteration + 1) hides TensorBoard's events
    from that step on that an earlier, killed process wrote."""

    def __init__(self, run_dir: str | os.PathLike, tensorboard: bool = True, purge_step: int | None = None):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._history = open(self.run_dir / "metrics.jsonl", "a")
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.run_dir / "tensorboard"), purge_step=purge_step)

    def scalars(self, step: int, values: dict[str, float]) -> None:
        self._history.write(json.dumps({"iteration": step, **values}) + "\n")
        self._history.flush()
        if self._tb is not None:
            for key, value in values.items():
                self._tb.add_scalar(key, value, step)

    def text(self, tag: str, text: str, step: int = 0) -> None:
        if self._tb is not None:
            self._tb.add_text(tag, text, step)

    def figure(self, tag: str, fig, step: int = 0) -> None:
        """A matplotlib figure as a TensorBoard image (the figure is closed)."""
        if self._tb is not None:
            self._tb.add_figure(tag, fig, step, close=True)

    def close(self) -> None:
        self._history.close()
        if self._tb is not None:
            self._tb.close()


class NullLogger:
    def scalars(self, step: int, values: dict[str, float]) -> None:
        pass

    def text(self, tag: str, text: str, step: int = 0) -> None:
        pass

    def figure(self, tag: str, fig, step: int = 0) -> None:
        pass

    def close(self) -> None:
        pass


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """The rows of a ``metrics.jsonl``, in order: every reader of the format uses this one check.

    Each line is one JSON object with an integer ``iteration``; a line that is not is one
    :class:`~fgr2r.errors.DataError` naming the line. The one exception is a last line without
    its newline that does not parse: the row a killed run was writing, left out.
    """
    from fgr2r.errors import DataError, os_error

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise (os_error(exc, path) if isinstance(exc, OSError) else
               DataError(f"not UTF-8 text ({exc.reason})", file=str(path))) from None
    lines = text.split("\n")
    rows = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            if number == len(lines):  # no newline after it: cut off mid-write
                break
            raise DataError(f"line {number} is not JSON", file=str(path)) from None
        if not isinstance(row, dict) or not isinstance(row.get("iteration"), int) or isinstance(row["iteration"], bool):
            raise DataError(f"line {number} is not a metrics record (an object with an integer iteration)",
                            file=str(path))
        rows.append(row)
    return rows
