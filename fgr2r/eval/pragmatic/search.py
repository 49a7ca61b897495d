"""The follower's search: up to ``beam`` complete routes per instruction, batched.

:func:`search_routes` and :func:`search_with_expansions` run the ``state_factored`` or the plain
``beam`` search (described in :mod:`fgr2r.eval.pragmatic`) through the backbone's interface;
:class:`Route` is a candidate, :class:`SearchState` a state the search expanded, and
:func:`check_supported` refuses the agents the search cannot drive.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from fgr2r.agents.base import Agent
from fgr2r.agents.batch import Batch
from fgr2r.data.graph import NavGraph
from fgr2r.eval.pragmatic.config import PragmaticConfig
from fgr2r.models.pointer import can_move, moved_to
from fgr2r.sim.panoramic import STOP, PanoramicEnv


@dataclass
class Route:
    """One complete route of an instruction: a candidate of pragmatic inference.

    ``viewpoints`` are global graph indices, the start first and one per move (STOP adds none);
    ``actions`` the environment actions taken (neighbour slots, ``-1`` = STOP, last when
    ``stopped``); ``trajectory`` the leaderboard list ``[[viewpoint_id, heading, elevation],
    ...]`` (radians) exactly as the environment records it (STOP repeats the last state).
    Scores are natural-log probabilities: ``follower`` log p_F(route | instruction), ``speaker``
    log p_S(instruction | route) (NaN until rescored). ``pointers`` (one per action) the
    sub-instruction each step read (all 0 without the module).
    """

    viewpoints: list[int]
    actions: list[int]
    trajectory: list[list]
    follower: float
    stopped: bool
    speaker: float = math.nan
    pointers: list[int] = field(default_factory=list)


@dataclass(frozen=True)
class SearchState:
    """A state the search expanded (ran the follower from): ``viewpoint`` a global graph index,
    ``heading`` and ``elevation`` the direction faced there (radians, absolute, as the
    environment records them), ``round`` the search's round (0: the root's), ``score`` the
    follower log-probability of the partial route expanded there (nats)."""

    viewpoint: int
    heading: float
    elevation: float
    round: int
    score: float


# ---------------------------------------------------------------------------------- batching helpers
def _take(x: Any, index: torch.Tensor) -> Any:
    """Rows ``index`` (1-D long) of every tensor or array inside a nested structure (tuples,
    lists, dicts, dataclasses); anything else (an int such as a STOP column) is shared."""
    if isinstance(x, torch.Tensor):
        return x[index.to(x.device)]
    if isinstance(x, np.ndarray):
        return x[index.cpu().numpy()]
    if isinstance(x, (tuple, list)):
        return type(x)(_take(v, index) for v in x)
    if isinstance(x, dict):
        return {k: _take(v, index) for k, v in x.items()}
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return dataclasses.replace(x, **{f.name: _take(getattr(x, f.name), index)
                                         for f in dataclasses.fields(x) if f.init})
    return x


def _cat(parts: Sequence[Any]) -> Any:
    """Concatenate structures of the same shape along their first (row) dimension."""
    first = parts[0]
    if isinstance(first, torch.Tensor):
        return torch.cat(list(parts), 0)
    if isinstance(first, (tuple, list)):
        return type(first)(_cat([p[i] for p in parts]) for i in range(len(first)))
    if isinstance(first, dict):
        return {k: _cat([p[k] for p in parts]) for k in first}
    if dataclasses.is_dataclass(first) and not isinstance(first, type):
        return dataclasses.replace(first, **{f.name: _cat([getattr(p, f.name) for p in parts])
                                             for f in dataclasses.fields(first) if f.init})
    return first


def _gather(groups: dict[Any, list[tuple[int, int]]], fetch: Callable[[Any], Any], n: int) -> Any:
    """Rows from several sources, back in the requested order: ``groups`` maps a source to its
    (output position, row) pairs; ``fetch(source)`` gives that source's structure."""
    parts, positions = [], []
    for source, pairs in groups.items():
        parts.append(_take(fetch(source), torch.tensor([r for _, r in pairs], dtype=torch.long)))
        positions.extend(p for p, _ in pairs)
    order = torch.empty(n, dtype=torch.long)
    order[torch.tensor(positions, dtype=torch.long)] = torch.arange(n)
    return _take(_cat(parts), order)


# ---------------------------------------------------------------------------------- the search
@dataclass(eq=False)
class _Node:
    """A partial or complete route: its last state, its score, and how it got there."""

    episode: int  # row of its instruction in the batch
    parent: _Node | None
    slot: int  # environment action that led here (-1: STOP; the root has none)
    viewpoint: int
    heading: float  # radians, absolute
    elevation: float
    view: int  # view index faced
    steps: int  # actions taken, STOP included
    score: float  # follower log-probability of the actions so far (nats)
    pointer: int = 0  # the sub-instruction its next step reads
    stopped: bool = False
    state: tuple[int, int] | None = None  # (chunk, row) of its model state in the state bank

    def chain(self) -> list[_Node]:
        out, node = [], self
        while node is not None:
            out.append(node)
            node = node.parent
        return out[::-1]


def _route(node: _Node, graph: NavGraph) -> Route:
    chain = node.chain()
    moves = [n for n in chain[1:] if n.slot != STOP]
    return Route(viewpoints=[chain[0].viewpoint] + [n.viewpoint for n in moves],
                 actions=[n.slot for n in chain[1:]],
                 trajectory=[[graph.viewpoints[n.viewpoint], float(n.heading), float(n.elevation)] for n in chain],
                 follower=float(node.score), stopped=node.stopped, pointers=[n.pointer for n in chain[:-1]])


@dataclass
class _Expansion:
    """One decoder step for N routes (rows) and every action A (columns)."""

    logp: np.ndarray  # (N, A) float64 log-probabilities, -inf on invalid actions
    valid: np.ndarray  # (N, A) bool
    stop: np.ndarray  # (N,) int64 the STOP column
    slot: np.ndarray  # (N, A) int64 environment action of each column (-1 STOP)
    viewpoint: np.ndarray  # (N, A) int64 state after the action
    heading: np.ndarray  # (N, A) float64
    elevation: np.ndarray  # (N, A) float64
    view: np.ndarray  # (N, A) int64
    pointer: np.ndarray  # (N, A) int64 the sub-instruction pointer after the action
    out: Any  # the backbone's StepOutput and StepInput, for committing chosen actions
    inp: Any


class _StateBank:
    """Model states of routes still to be expanded, kept by the round that produced them (so a
    route chosen from an older part of the frontier finds its state again)."""

    def __init__(self):
        self.chunks: dict[int, Any] = {}
        self._next = 0

    def add(self, state: Any) -> int:
        self.chunks[self._next] = state
        self._next += 1
        return self._next - 1

    def gather(self, refs: Sequence[tuple[int, int]]) -> Any:
        groups: dict[int, list[tuple[int, int]]] = {}
        for pos, (chunk, row) in enumerate(refs):
            groups.setdefault(chunk, []).append((pos, row))
        return _gather(groups, self.chunks.__getitem__, len(refs))

    def keep_only(self, chunks: set[int]) -> None:
        for c in [c for c in self.chunks if c not in chunks]:
            del self.chunks[c]


class _Searcher:
    """Shared by both searches: the batch, the model, and one batched expansion."""

    def __init__(self, agent: Agent, graph: NavGraph, batch: Batch, features):
        self.agent, self.bb, self.mod = agent, agent.backbone, agent.subinstr
        self.graph, self.batch, self.features = graph, batch, features
        self.device = batch.ids.device
        self.look = PanoramicEnv(graph)  # observes arbitrary states (reset_arrays is stateless)
        self.mover = PanoramicEnv(graph)  # applies every candidate action to find successor states
        self.text, state0 = self.bb.encode(batch)
        self.bank = _StateBank()
        chunk = self.bank.add(state0)
        start_obs = self.look.reset_arrays(batch.start, batch.goal, batch.heading)
        # per instruction, every state expanded, in order: the physical traversal walks through them
        self.expanded: list[list[SearchState]] = [[] for _ in range(len(batch))]
        self.rounds = 0
        self.roots = [_Node(b, None, STOP, int(batch.start[b]), float(start_obs.heading[b]),
                            float(start_obs.elevation[b]), int(start_obs.view_index[b]), 0, 0.0, 0,
                            state=(chunk, b)) for b in range(len(batch))]

    def expand(self, nodes: Sequence[_Node]) -> _Expansion:
        """One decoder step from each of ``nodes``; both searches expand through here only, each
        round's nodes grouped by instruction in the order the round chose them, so this is where
        the expansion order is recorded."""
        bb, mod, batch = self.bb, self.mod, self.batch
        for x in nodes:
            self.expanded[x.episode].append(SearchState(x.viewpoint, x.heading, x.elevation, self.rounds, x.score))
        self.rounds += 1
        n = len(nodes)
        ep = np.array([x.episode for x in nodes], dtype=np.int64)
        ep_t = torch.from_numpy(ep)
        obs = self.look.reset_arrays(np.array([x.viewpoint for x in nodes]), batch.goal[ep],
                                     np.array([x.heading for x in nodes]), np.array([x.elevation for x in nodes]))
        inp = bb.observe(obs, self.features)
        state = self.bank.gather([x.state for x in nodes])
        text = _take(self.text, ep_t)
        pointer = torch.tensor([x.pointer for x in nodes], dtype=torch.long, device=self.device)
        if mod is not None:
            dev = batch.spans.device
            word_mask = mod.word_mask(_take(batch.spans, ep_t), pointer, batch.sub_count[ep_t.to(dev)].to(self.device),
                                      batch.eos[ep_t.to(dev)].to(self.device))
        else:
            word_mask = text.mask
        out = bb.step(text, word_mask, inp, state)
        logp = torch.log_softmax(out.logits.float(), -1).double().cpu().numpy()  # (N, A)
        valid = inp.valid.cpu().numpy()
        a = valid.shape[1]
        columns = [torch.full((n,), k, dtype=torch.long, device=self.device) for k in range(a)]
        slot = np.stack([bb.env_actions(col, inp, obs) for col in columns], 1)  # (N, A)
        # the state after each valid move, from the environment itself: heading and view as it records them
        rows, cols = np.nonzero(valid & (slot >= 0))
        nxt = {k: np.repeat(getattr(obs, k)[:, None], a, 1).copy() for k in ("viewpoint", "heading", "elevation")}
        nxt["view"] = np.repeat(obs.view_index[:, None], a, 1).copy()
        if len(rows):
            self.mover.reset_arrays(obs.viewpoint[rows], np.full(len(rows), -1), obs.heading[rows], obs.elevation[rows])
            moved = self.mover.step(slot[rows, cols])
            for k in ("viewpoint", "heading", "elevation"):
                nxt[k][rows, cols] = getattr(moved, k)
            nxt["view"][rows, cols] = moved.view_index
        next_pointer = np.repeat(pointer.cpu().numpy()[:, None], a, 1)
        if mod is not None:
            count = batch.sub_count[ep_t.to(batch.sub_count.device)].to(self.device)
            ptr, count_np = pointer.cpu().numpy(), count.cpu().numpy()
            # the rollout's rule (fgr2r.models.pointer): predicted shifts need no sub-paths
            can = torch.from_numpy(can_move(ptr, count_np)).to(self.device)
            # min_steps is refused by check_supported: every route may shift after any action
            after_one = torch.ones(n, dtype=torch.long, device=self.device)
            for k, col in enumerate(columns):  # the shifting module sees the direction of the action taken
                logit = mod(out.h, out.c, bb.chosen_visual(out, inp, col), out.attended, pointer, count)
                shift = mod.decide(mod.shift_probability(logit), can, after_one).cpu().numpy()
                next_pointer[:, k] = moved_to(ptr, shift, count_np)
        return _Expansion(logp, valid, bb.stop_action(inp).cpu().numpy(), slot, nxt["viewpoint"], nxt["heading"],
                          nxt["elevation"], nxt["view"], next_pointer, out, inp)

    def successor(self, parent: _Node, e: _Expansion, row: int, col: int) -> _Node:
        stopped = col == int(e.stop[row])
        return _Node(parent.episode, parent, int(e.slot[row, col]), int(e.viewpoint[row, col]),
                     float(e.heading[row, col]), float(e.elevation[row, col]), int(e.view[row, col]),
                     parent.steps + 1, parent.score + float(e.logp[row, col]), int(e.pointer[row, col]), stopped)

    def store_states(self, e: _Expansion, picks: Sequence[tuple[_Node, int, int]]) -> None:
        """Commit each picked (node, row, column) and keep the model states in one new chunk."""
        if not picks:
            return
        n = e.logp.shape[0]
        groups: dict[int, list[tuple[int, int]]] = {}
        for pos, (_, row, col) in enumerate(picks):
            groups.setdefault(col, []).append((pos, row))

        def commit(col: int):
            return self.bb.commit(e.out, e.inp, torch.full((n,), col, dtype=torch.long, device=self.device))

        chunk = self.bank.add(_gather(groups, commit, len(picks)))
        for pos, (node, _, _) in enumerate(picks):
            node.state = (chunk, pos)

    def complete(self, node: _Node) -> bool:
        return node.stopped or node.steps >= self.bb.max_steps


def _episode_rows(nodes: Sequence[_Node]) -> dict[int, list[int]]:
    rows: dict[int, list[int]] = {}
    for r, x in enumerate(nodes):
        rows.setdefault(x.episode, []).append(r)
    return rows


def _valid_columns(e: _Expansion, row: int):
    return np.flatnonzero(e.valid[row])


def _open_key(node: _Node) -> tuple[int, int, int]:
    """The state a partial route is factored on: where it stands, the view it faces, and the
    sub-instruction its next step reads (always 0 without the module)."""
    return node.viewpoint, node.view, node.pointer


def _end_key(node: _Node) -> tuple[int, int]:
    """The end state of a complete route: once stopped, the pointer no longer matters."""
    return node.viewpoint, node.view


class _FactoredSearch:
    """One instruction's state-factored search: the best route to each state, a frontier of the
    states not yet expanded, and the complete routes held under their end states."""

    def __init__(self, root: _Node, beam: int):
        self.beam = beam
        self.open: dict[tuple, list] = {_open_key(root): [root, True]}  # state -> [best route there, expanded]
        self.held: dict[tuple, list] = {}  # end state -> [best complete route there, taken]
        self.done: dict[tuple, _Node] = {}  # end state -> the candidate taken

    def better(self, key: tuple, score: float, complete: bool) -> bool:
        table = self.held if complete else self.open
        return key not in table or table[key][0].score < score

    def put(self, key: tuple, node: _Node, complete: bool) -> None:
        (self.held if complete else self.open)[key] = [node, False]

    def choose(self) -> list[_Node]:
        """The next routes to expand; empty once the instruction has ``beam`` candidates or
        nothing is left to consider."""
        while len(self.done) < self.beam:
            pool = [(entry[0].score, key, False) for key, entry in self.open.items() if not entry[1]]
            pool += [(entry[0].score, key, True) for key, entry in self.held.items() if not entry[1]]
            if not pool:
                return []
            frontier = []
            for _, key, complete in heapq.nlargest(self.beam, pool, key=lambda p: p[0]):
                table = self.held if complete else self.open
                table[key][1] = True
                node = table[key][0]
                if not complete:
                    frontier.append(node)
                elif key not in self.done or self.done[key].score < node.score:
                    self.done[key] = node
            if len(self.done) >= self.beam:
                return []
            if frontier:
                return frontier
        return []

    def live(self) -> list[_Node]:
        return [entry[0] for entry in self.open.values() if not entry[1]]

    def routes(self) -> list[_Node]:
        return sorted(self.done.values(), key=lambda x: x.score, reverse=True)[: self.beam]


def search_routes(agent: Agent, graph: NavGraph, batch: Batch, features, beam: int,
                  search: str = "state_factored") -> list[list[Route]]:
    """Complete routes for each of the B instructions of ``batch``: per instruction at most
    ``beam`` :class:`Route` s, best follower log-probability first (see :mod:`fgr2r.eval.pragmatic` for
    the two ``search`` kinds). Dropout is off during the search; the agent's mode is restored."""
    return search_with_expansions(agent, graph, batch, features, beam, search)[0]


@torch.no_grad()
def search_with_expansions(agent: Agent, graph: NavGraph, batch: Batch, features, beam: int,
                           search: str = "state_factored") -> tuple[list[list[Route]], list[list[SearchState]]]:
    """:func:`search_routes`, and for each of the B instructions the states the search expanded,
    in expansion order (the root first): ``(routes (B lists), expanded (B lists))``."""
    check_supported(agent)
    PragmaticConfig(beam=beam, weight=0.0, search=search)  # the same checks and messages
    was_training = agent.training
    agent.eval()
    try:
        s = _Searcher(agent, graph, batch, features)
        if search == "beam":
            finals = _plain_beam(s, beam)
        else:
            finals = _state_factored(s, beam)
    finally:
        agent.train(was_training)
    return [[_route(x, graph) for x in nodes] for nodes in finals], s.expanded


def _state_factored(s: _Searcher, beam: int) -> list[list[_Node]]:
    searches = [_FactoredSearch(root, beam) for root in s.roots]
    frontier = [[root] for root in s.roots]
    while any(frontier):
        nodes = [x for f in frontier for x in f]
        e = s.expand(nodes)
        picks = []
        for b, rows in _episode_rows(nodes).items():
            fs = searches[b]
            for r in rows:
                parent = nodes[r]
                for c in _valid_columns(e, r):
                    child = s.successor(parent, e, r, int(c))
                    complete = s.complete(child)
                    key = _end_key(child) if complete else _open_key(child)
                    if fs.better(key, child.score, complete):
                        fs.put(key, child, complete)
                        if not complete:
                            picks.append((child, r, int(c)))
        # only routes that are still the best to their state may ever be expanded: commit those
        s.store_states(e, [p for p in picks if searches[p[0].episode].open[_open_key(p[0])][0] is p[0]])
        frontier = [fs.choose() for fs in searches]
        live = {x.state[0] for fs in searches for x in fs.live()} | {x.state[0] for f in frontier for x in f}
        s.bank.keep_only(live)
    return [fs.routes() for fs in searches]


def _plain_beam(s: _Searcher, beam: int) -> list[list[_Node]]:
    done: list[list[_Node]] = [[] for _ in s.roots]
    frontier = [[root] for root in s.roots]
    while any(frontier):
        nodes = [x for f in frontier for x in f]
        e = s.expand(nodes)
        frontier = [[] for _ in s.roots]
        picks = []
        for b, rows in _episode_rows(nodes).items():
            options = [(float(nodes[r].score + e.logp[r, c]), r, int(c)) for r in rows for c in _valid_columns(e, r)]
            # nlargest is sorted(..., reverse=True)[:beam]: ties keep the first action, as argmax does
            for _, r, c in heapq.nlargest(beam, options, key=lambda o: o[0]):
                child = s.successor(nodes[r], e, r, c)
                if s.complete(child):
                    done[b].append(child)
                else:
                    frontier[b].append(child)
                    picks.append((child, r, c))
            if len(done[b]) >= beam:
                frontier[b] = []
        live = {id(x) for f in frontier for x in f}
        s.store_states(e, [p for p in picks if id(p[0]) in live])
        s.bank.keep_only({x.state[0] for f in frontier for x in f})
    return [sorted(d, key=lambda x: x.score, reverse=True)[:beam] for d in done]


def check_supported(agent: Agent) -> None:
    """Refuse, in one line, what the search cannot drive."""
    bb = agent.backbone
    if bb.action_space != "panoramic":
        raise ValueError(f"pragmatic inference searches panoramic routes; {type(bb).__name__} uses the "
                         f"'{bb.action_space}' action space (use speaker_follower, selfmonitor or envdrop)")
    if agent.subinstr is not None and agent.subinstr.cfg.reread_on_backtrack:
        raise ValueError("pragmatic inference follows predicted shifts only: "
                         "subinstr_module.reread_on_backtrack=true is not supported")
    if agent.subinstr is not None and agent.subinstr.cfg.min_steps != 1:
        raise ValueError("pragmatic inference keeps no per-route step count: "
                         "subinstr_module.min_steps other than 1 is not supported")
