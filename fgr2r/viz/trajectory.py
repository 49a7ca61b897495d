"""Top-down pictures of an episode: the floor plan, the human sub-paths, the agent's path coloured
by the sub-instruction it was reading, its predicted shift points, and the instruction below."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path
from typing import Sequence

import numpy as np

from fgr2r.data.episodes import Episode
from fgr2r.data.graph import NavGraph

FLOOR_GAP = 1.5  # metres of height between viewpoint clusters that makes a new floor


def floors(heights: np.ndarray, gap: float = FLOOR_GAP) -> np.ndarray:
    """Floor index per viewpoint (0 = lowest), splitting the sorted heights at gaps > ``gap``."""
    order = np.argsort(heights)
    jumps = np.concatenate([[0], np.diff(heights[order]) > gap]).cumsum()
    out = np.empty(len(heights), dtype=np.int64)
    out[order] = jumps
    return out


def plot_episode(graph: NavGraph, episode: Episode, trajectory: Sequence[str] | None = None,
                 steps: Sequence[dict] | None = None, out: str | os.PathLike | None = None, title: str = ""):
    """Draw one episode; returns the matplotlib figure (saved as PNG when ``out`` is given).

    ``trajectory``: the agent's viewpoint ids; ``steps``: the per-step records of an evaluation
    (``pointer``, ``shift``) so the agent's path is coloured by sub-instruction and shifts marked.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cmap = plt.get_cmap("tab10")
    ids = graph.scan_viewpoints(episode.scan)
    pos = graph.positions[ids]
    floor = floors(pos[:, 2])
    path = graph.indices(episode.scan, episode.path)
    visited = set(path.tolist()) | ({graph.index(episode.scan, v) for v in trajectory} if trajectory else set())
    shown = {int(floor[np.searchsorted(ids, v)]) for v in visited}
    fig, ax = plt.subplots(figsize=(8, 8.8))
    # the floor plan: edges and viewpoints, the episode's floors dark, others faint
    for i in ids:
        for j in graph.neighbours[i][graph.neighbours[i] > i]:
            f = floor[np.searchsorted(ids, i)]
            ax.plot(*graph.positions[[i, j], :2].T, color="0.75" if f in shown else "0.93", lw=0.6, zorder=1)
    on = np.isin(floor, list(shown))
    ax.scatter(pos[on, 0], pos[on, 1], s=6, color="0.55", zorder=2)
    ax.scatter(pos[~on, 0], pos[~on, 1], s=4, color="0.9", zorder=2)
    # the human sub-paths, thick and pale
    subs = episode.sub_paths or ((0, len(path) - 1),)
    for k, (s, e) in enumerate(subs):
        seg = graph.positions[path[s:e + 1], :2]
        ax.plot(seg[:, 0], seg[:, 1], color=cmap(k % 10), lw=7, alpha=0.35, solid_capstyle="round", zorder=3)
    # the agent: each move coloured by the sub-instruction it was reading
    if trajectory:
        walk = graph.indices(episode.scan, trajectory)
        pointers = [int(st.get("pointer", 0)) for st in steps] if steps else [0] * len(walk)
        for t in range(len(walk) - 1):
            k = pointers[min(t, len(pointers) - 1)]
            ax.annotate("", xy=graph.positions[walk[t + 1], :2], xytext=graph.positions[walk[t], :2],
                        arrowprops=dict(arrowstyle="-|>", color=cmap(k % 10), lw=2), zorder=5)
        if steps:
            vp_index = {v: graph.index(episode.scan, v) for v in {st["viewpoint"] for st in steps}}
            for st in steps:
                if st.get("shift"):
                    x, y = graph.positions[vp_index[st["viewpoint"]], :2]
                    ax.scatter([x], [y], marker="D", s=70, facecolor="white", edgecolor="black", zorder=6)
    start, goal = graph.positions[path[0], :2], graph.positions[path[-1], :2]
    ax.scatter(*start, marker="s", s=120, color="tab:green", edgecolor="black", zorder=7, label="start")
    ax.scatter(*goal, marker="*", s=260, color="tab:red", edgecolor="black", zorder=7, label="goal")
    ax.scatter([], [], marker="D", facecolor="white", edgecolor="black", label="predicted shift")
    # frame the episode: the viewpoints it visits, with a margin of a few metres
    frame = graph.positions[list(visited), :2]
    lo, hi = frame.min(0) - 4.0, frame.max(0) + 4.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or f"{episode.instr_id} ({episode.scan})", fontsize=10)
    ax.set_xticks([])
    ax.set_yticks([])
    _instruction_text(fig, episode, cmap)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110, bbox_inches="tight")
    return fig


def _instruction_text(fig, episode: Episode, cmap) -> None:
    """The instruction under the plan, each sub-instruction in its sub-path's colour."""
    subs = episode.sub_instructions or (tuple(episode.instruction.split()),)
    y = 0.07
    line = ""
    lines: list[list[tuple[str, int]]] = [[]]
    for k, words in enumerate(subs):
        for chunk in textwrap.wrap(" ".join(words), 90):
            if len(line) + len(chunk) > 90:
                lines.append([])
                line = ""
            lines[-1].append((chunk, k))
            line += chunk + " "
    for row in lines:
        x = 0.06
        for chunk, k in row:
            t = fig.text(x, y, chunk, color=cmap(k % 10), fontsize=9, family="monospace", weight="bold")
            x += 0.0072 * (len(chunk) + 1)
            del t
        y -= 0.03
