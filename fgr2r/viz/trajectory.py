"""Top-down pictures of an episode: the floor plan, the human sub-paths, the agent's path coloured
by the sub-instruction it was reading, its predicted shift points, and the instruction below."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np

from fgr2r.atomic import save_figure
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


TEXT_SIZE = 9  # points, the instruction under the plan
FIG_WIDTH = 8.0  # inches
PLAN_HEIGHT = 8.0  # inches, the floor plan and its title
DPI = 110  # the text is laid out at the resolution it is drawn at (hinting changes glyph widths)


def plot_episode(graph: NavGraph, episode: Episode, trajectory: Sequence[str] | None = None,
                 steps: Sequence[dict] | None = None, out: str | os.PathLike | None = None, title: str = ""):
    """Draw one episode; returns the matplotlib figure (saved as PNG when ``out`` is given).

    The human path with its sub-paths in colours (pale and thick; a single-viewpoint sub-path
    is a pale disc), the agent's path (``trajectory``: its viewpoint ids) with each move in the
    colour of the sub-instruction it was reading, its predicted shifts (white diamonds), start
    and goal, and the instruction below with each sub-instruction in its colour. ``steps`` are
    the per-step records of an evaluation (``pointer``, ``shift``): the move from
    ``trajectory[t]`` is coloured by ``steps[t]["pointer"]``, and a shift at step t is marked
    where the agent decided it, on arriving at ``trajectory[t + 1]``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    cmap = plt.get_cmap("tab10")
    ids = graph.scan_viewpoints(episode.scan)
    pos = graph.positions[ids]
    floor = floors(pos[:, 2])
    path = graph.indices(episode.scan, episode.path)
    walk = graph.indices(episode.scan, trajectory) if trajectory else np.zeros(0, dtype=np.int64)
    visited = set(path.tolist()) | set(walk.tolist())
    shown = {int(floor[np.searchsorted(ids, v)]) for v in visited}
    fig = plt.figure(figsize=(FIG_WIDTH, PLAN_HEIGHT), dpi=DPI)
    ax = fig.add_axes((0.03, 0.03, 0.94, 0.91))
    # the floor plan: edges and viewpoints, the episode's floors dark, others faint
    on = np.isin(floor, list(shown))
    segs = {True: [], False: []}
    for i, f_on in zip(ids, on):
        for j in graph.neighbours[i][graph.neighbours[i] > i]:
            segs[bool(f_on)].append(graph.positions[[i, j], :2])
    for flag, colour in ((False, "0.93"), (True, "0.75")):
        if segs[flag]:
            ax.add_collection(LineCollection(segs[flag], colors=colour, linewidths=0.6, zorder=1))
    ax.scatter(pos[on, 0], pos[on, 1], s=6, color="0.55", zorder=2)
    ax.scatter(pos[~on, 0], pos[~on, 1], s=4, color="0.9", zorder=2)
    # the human sub-paths, thick and pale
    subs = episode.sub_paths or ((0, len(path) - 1),)
    for k, (s, e) in enumerate(subs):
        seg = graph.positions[path[s:e + 1], :2]
        if s == e:
            ax.scatter(seg[:, 0], seg[:, 1], s=260, color=cmap(k % 10), alpha=0.35, linewidths=0, zorder=3)
        else:
            ax.plot(seg[:, 0], seg[:, 1], color=cmap(k % 10), lw=7, alpha=0.35, solid_capstyle="round", zorder=3)
    # the agent: each move coloured by the sub-instruction it was reading
    if len(walk):
        pointers = [int(st.get("pointer", 0)) for st in steps] if steps else [0] * len(walk)
        for t in range(len(walk) - 1):
            k = pointers[min(t, len(pointers) - 1)]
            ax.annotate("", xy=graph.positions[walk[t + 1], :2], xytext=graph.positions[walk[t], :2],
                        arrowprops={"arrowstyle": "-|>", "color": cmap(k % 10), "lw": 2}, zorder=5)
        shifts = [walk[min(t + 1, len(walk) - 1)] for t, st in enumerate(steps or ()) if st.get("shift")]
        if shifts:
            xy = graph.positions[shifts, :2]
            ax.scatter(xy[:, 0], xy[:, 1], marker="D", s=70, facecolor="white", edgecolor="black", zorder=6)
    start, goal = graph.positions[path[0], :2], graph.positions[path[-1], :2]
    ax.scatter(*start, marker="s", s=120, color="tab:green", edgecolor="black", zorder=7)
    ax.scatter(*goal, marker="*", s=260, color="tab:red", edgecolor="black", zorder=7)
    # frame the episode: the viewpoints it visits, with a margin of a few metres
    frame = graph.positions[list(visited), :2]
    lo, hi = frame.min(0) - 4.0, frame.max(0) + 4.0
    ax.legend(handles=_legend_handles(cmap), loc="upper right", fontsize=8)
    ax.set_title(title or f"{episode.instr_id} ({episode.scan})", fontsize=10)
    ax.set_xticks([])
    ax.set_yticks([])
    _instruction_text(fig, ax, episode, cmap)
    _frame(fig, ax, lo, hi)
    if out is not None:
        save_figure(fig, out)
    return fig


LEGEND = ("reference path: the human sub-paths, one colour each", "agent's path: each move in the colour of "
          "the sub-instruction it read", "predicted shift: the agent moved on to the next sub-instruction",
          "start", "goal")


def _legend_handles(cmap) -> list:
    """Stand-ins for the legend (:data:`LEGEND`): the pale reference, the agent's arrows, the
    shift diamonds, start and goal."""
    from matplotlib.lines import Line2D

    reference, agent, shift, start, goal = LEGEND
    return [Line2D([], [], color=cmap(0), lw=7, alpha=0.35, solid_capstyle="round", label=reference),
            Line2D([], [], color=cmap(0), lw=2, marker=">", markersize=6, label=agent),
            Line2D([], [], ls="", marker="D", markersize=7, markerfacecolor="white", markeredgecolor="black",
                   label=shift),
            Line2D([], [], ls="", marker="s", markersize=9, color="tab:green", markeredgecolor="black", label=start),
            Line2D([], [], ls="", marker="*", markersize=13, color="tab:red", markeredgecolor="black", label=goal)]


def _frame(fig, ax, lo: np.ndarray, hi: np.ndarray) -> None:
    """Show at least [lo, hi] (metres) at equal scale, widening the short side to fill the axes."""
    box = ax.get_position()
    w_in, h_in = box.width * fig.get_figwidth(), box.height * fig.get_figheight()
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    scale = max(half[0] / w_in, half[1] / h_in)  # metres per inch
    ax.set_xlim(centre[0] - scale * w_in, centre[0] + scale * w_in)
    ax.set_ylim(centre[1] - scale * h_in, centre[1] + scale * h_in)
    ax.set_aspect("equal", adjustable="box")


def layout_words(sub_instructions: Sequence[Sequence[str]], columns: int) -> list[list[tuple[int, int, str]]]:
    """Flow the words into lines of at most ``columns`` characters (a longer word gets its own
    line); per line, ``(column, sub-instruction, text)`` runs of consecutive words of one
    sub-instruction."""
    lines: list[list[tuple[int, int, str]]] = [[]]
    col = 0
    for k, words in enumerate(sub_instructions):
        for w in words:
            if col and col + len(w) > columns:
                lines.append([])
                col = 0
            row = lines[-1]
            if row and row[-1][1] == k:
                c0, _, text = row[-1]
                row[-1] = (c0, k, text + " " + w)
            else:
                row.append((col, k, w))
            col += len(w) + 1
    return lines


def _instruction_text(fig, ax, episode: Episode, cmap) -> None:
    """The instruction under the plan, each sub-instruction in its sub-path's colour; the figure
    grows by the height of the text (so TensorBoard's canvas, which is not cropped, shows it)."""
    subs = episode.sub_instructions or (tuple(episode.instruction.split()),)
    renderer = fig.canvas.get_renderer()
    probe = fig.text(0, 0, "M" * 20, fontsize=TEXT_SIZE, family="monospace", weight="bold")
    char_w = probe.get_window_extent(renderer).width / 20 / fig.dpi  # inches per character
    probe.remove()
    margin = 0.3  # inches left and right
    lines = layout_words(subs, max(int((FIG_WIDTH - 2 * margin) / char_w), 10))
    line_h = 1.45 * TEXT_SIZE / 72  # inches
    text_h = len(lines) * line_h + 0.25
    height = PLAN_HEIGHT + text_h
    fig.set_size_inches(FIG_WIDTH, height)
    ax.set_position((0.03, (text_h + 0.1) / height, 0.94, (PLAN_HEIGHT - 0.55) / height))
    for r, row in enumerate(lines):
        y = (text_h - 0.1 - (r + 1) * line_h) / height
        for col, k, text in row:
            fig.text((margin + col * char_w) / FIG_WIDTH, y, text, color=cmap(k % 10), fontsize=TEXT_SIZE,
                     family="monospace", weight="bold")


def add_episode_figures(writer, tag: str, graph: NavGraph, episodes: Sequence[Episode],
                        trajectories: Mapping[str, Sequence[str]], steps: Mapping[str, Sequence[dict]],
                        global_step: int, title: str = "") -> int:
    """Render ``episodes`` (those evaluated) to TensorBoard images ``<tag>/<instr_id>`` with
    ``writer.add_figure`` (a ``SummaryWriter``); returns how many were written."""
    n = 0
    for ep in episodes:
        if ep.instr_id not in trajectories:
            continue
        fig = plot_episode(graph, ep, trajectories[ep.instr_id], steps.get(ep.instr_id),
                           title=f"{ep.instr_id} {title}".strip())
        writer.add_figure(f"{tag}/{ep.instr_id}", fig, global_step=global_step, close=True)
        n += 1
    return n
