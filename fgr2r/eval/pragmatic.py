"""Pragmatic inference (Speaker-Follower, Fried et al. 2018): search, rescore with the speaker, choose.

An evaluation mode beside the greedy rollout of :mod:`fgr2r.eval.evaluate`, never the default
(``shared/docs/agents.md`` §2.6):

1. **Search.** For every instruction the follower's search yields up to ``beam`` complete routes
   (:func:`search_routes`), each with its follower log-probability F = sum over its steps of
   log pi(a_t), the final STOP included (a route that runs out of steps has no STOP term).
2. **Rescore.** The speaker gives each route S = log p(instruction | route), teacher-forced
   (:func:`speaker_log_probs`).
3. **Combine and choose.** Each route scores lambda S / sigma_S + (1 - lambda) F / sigma_F, where
   sigma_S and sigma_F are the standard deviations of S and F over *all* candidates of the split
   (:func:`combine_scores`); the route with the highest score is the instruction's trajectory,
   scored by the usual metrics. lambda = 0.95 officially; lambda = 0 is the search alone.

Two searches (``search``), both batched over instructions and over each instruction's routes:

- ``state_factored`` (the official pragmatic setting): a best-first search over world states
  (viewpoint, view faced, and with the sub-instruction module the sub-instruction pointer). Only
  the best-scoring partial route to each state is kept; each round expands the ``beam``
  best-scoring states not yet expanded, from the whole frontier, not only the last round's
  successors; a route that stops (or runs out of steps) is held under its end state and becomes
  a candidate when it is among the ``beam`` best of the frontier. An instruction is finished with
  ``beam`` candidates (distinct end states) or an empty frontier.
- ``beam``: plain beam search, synchronous in time: each round keeps the ``beam`` best
  successors of the current beam; stopped ones are candidates. With ``beam`` 1 this is exactly
  the greedy (argmax) rollout.

The backbone is driven only through the :class:`~fgr2r.agents.base.Backbone` interface, so any
panoramic backbone works (Speaker-Follower, Self-Monitoring, EnvDrop); the low-level Seq2Seq is
refused. With ``subinstr=true`` each route follows its own predicted shifts: the pointer is part
of the route's state (its sub-instruction attention and its shifting module's input), it moves as
in :meth:`fgr2r.agents.base.Agent.rollout` at evaluation (p_shift above the threshold), and it is
part of the state key of the state-factored search. ``reread_on_backtrack`` is refused.

**Physical traversal** (``physical_traversal``, the official ``--physical_traversal``; off by
default). A search-based agent that reports only its chosen route hides the walking its search
needed, so the leaderboard asks for the trajectory it would physically walk: every state the
search expanded, in expansion order (round by round; within a round in the order the round took
them, best score first), joined by the graph's shortest paths, and at the end the walk to the
chosen route's end (:func:`physical_traversal`). On a connecting walk each move faces the next
viewpoint, elevation 0, as the environment moves; at an expanded state the agent turns in place
to that state's heading and elevation; consecutive identical entries collapse into one; a chosen
route that stopped ends with its STOP, which the environment records as a repeat of the last
state. The metrics are the usual ones on that trajectory: NE and SR read only its last viewpoint
(the chosen route's end), so they do not change, while PL (and with it SPL, OSR, nDTW, CLS)
becomes that of the whole walk (the official test entry's TL of 1257 m). Either way the search,
the candidates and the choice are the same, ``pragmatic_<split>.json`` keeps the chosen route,
and its summary gives the mean traversal length (metres) beside the mean chosen-route length.
A route that ran out of steps ends at a state that was never expanded; it is reached by the
final walk only. With ``beam`` 1 and the plain ``beam`` search nothing but the greedy route is
expanded, so the traversal is the greedy trajectory.

Deviations from the official code, stated: a state is (viewpoint, view index faced), the
official (viewpoint, discretised heading, elevation); the official loop ends as soon as every
instruction of a batch chose only complete routes in a round, here an instruction keeps
choosing until it has ``beam`` candidates or nothing left to expand.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from fgr2r.atomic import write_json
from fgr2r.agents.base import Agent
from fgr2r.agents.batch import Batch, EncodedEpisode, collate
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.eval.evaluate import EvalResult
from fgr2r.eval.metrics import navigation_error, path_length, success
from fgr2r.eval.score import score
from fgr2r.models.speaker import Speaker, encode_instructions, path_inputs
from fgr2r.sim.panoramic import STOP, PanoramicEnv
from fgr2r.text.tokenizer import Vocab

SEARCHES = ("state_factored", "beam")


@dataclass(frozen=True)
class PragmaticConfig:
    """Options of pragmatic inference (``pragmatic`` in ``fgr2r/conf/eval.yaml``)."""

    beam: int = 40  # routes kept per instruction: the search's width and the most candidates
    weight: float = 0.95  # lambda, the speaker's share in lambda S/sigma_S + (1 - lambda) F/sigma_F
    search: str = "state_factored"  # state_factored (official) | beam (plain; beam 1 = greedy)
    batch_size: int = 16  # instructions searched at once (the official 15)
    speaker_batch_size: int = 256  # routes the speaker scores at once
    physical_traversal: bool = False  # the trajectory is every expanded state, walked, then the chosen end

    def __post_init__(self):
        if isinstance(self.beam, bool) or not isinstance(self.beam, int) or self.beam < 1:
            raise ValueError(f"pragmatic.beam must be an integer >= 1, got {self.beam!r}")
        if not isinstance(self.weight, (int, float)) or not 0.0 <= float(self.weight) <= 1.0:
            raise ValueError(f"pragmatic.weight must be in [0, 1], got {self.weight!r}")
        if self.search not in SEARCHES:
            raise ValueError(f"pragmatic.search={self.search!r}; known: {', '.join(SEARCHES)}")
        for name in ("batch_size", "speaker_batch_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"pragmatic.{name} must be an integer >= 1, got {value!r}")
        if not isinstance(self.physical_traversal, bool):  # a ValueError, as every bad setting: one line, exit 2
            raise ValueError(  # noqa: TRY004
                f"pragmatic.physical_traversal must be true or false, got {self.physical_traversal!r}")

    @property
    def needs_speaker(self) -> bool:
        return self.weight > 0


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
            ptr = pointer.cpu().numpy()
            # as the rollout: no shift past the last sub-instruction (predicted shifts need no sub-paths)
            can = torch.from_numpy(ptr < count.cpu().numpy() - 1).to(self.device)
            # min_steps is refused by check_supported: every route may shift after any action
            after_one = torch.ones(n, dtype=torch.long, device=self.device)
            for k, col in enumerate(columns):  # the shifting module sees the direction of the action taken
                logit = mod(out.h, out.c, bb.chosen_visual(out, inp, col), out.attended, pointer, count)
                shift = mod.decide(mod.shift_probability(logit), can, after_one).cpu().numpy()
                next_pointer[:, k] = np.minimum(ptr + shift, count.cpu().numpy() - 1)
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
    ``beam`` :class:`Route` s, best follower log-probability first (see the module docstring for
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


# ---------------------------------------------------------------------------------- the speaker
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


def check_speaker(speaker: Speaker, vocab: Vocab, feature_dim: int, file: str | None = None) -> None:
    """The speaker must read the follower's view features and know the follower's words: a
    :class:`DataError` naming ``file`` and the field otherwise."""
    if speaker.feature_dim != feature_dim:
        raise DataError(f"the speaker reads {speaker.feature_dim}-dim view features, the follower's are "
                        f"{feature_dim}-dim", file=file, field="feature_dim")
    ours = set(speaker.vocab.words) - set(speaker.vocab.specials)
    theirs = set(vocab.words) - set(vocab.specials)
    if ours != theirs:
        only_s, only_f = sorted(ours - theirs), sorted(theirs - ours)
        e_s = f" (e.g. {only_s[0]!r})" if only_s else ""
        e_f = f" (e.g. {only_f[0]!r})" if only_f else ""
        raise DataError(f"the speaker's vocabulary does not match the follower's: speaker-only words {len(only_s)}{e_s}, "
                        f"follower-only words {len(only_f)}{e_f} (train both on the same R2R train split)",
                        file=file, field="vocab")


def load_pragmatic_speaker(path: str | os.PathLike, vocab: Vocab, features, follower_features_kind: str | None = None,
                           device: str | torch.device = "cpu") -> Speaker:
    """A speaker checkpoint (``python -m fgr2r.speak train``) checked against the follower: its
    vocabulary (``vocab``), feature size (``features.dim``) and, when given, the kind of view
    features its run was trained on. Problems are one-line :class:`DataError` s naming the file."""
    from fgr2r.train.speaker import load_speaker

    file = str(path)
    if not Path(path).is_file():
        raise DataError("no such speaker checkpoint (pragmatic.speaker)", file=file)
    loaded = load_speaker(path, device)
    check_speaker(loaded.speaker, vocab, features.dim, file)
    kind = OmegaConf.select(loaded.config, "features.kind", default=None)
    if follower_features_kind is not None and kind is not None and kind != follower_features_kind:
        raise DataError(f"the speaker was trained on '{kind}' view features, the follower on "
                        f"'{follower_features_kind}'", file=file, field="config.features.kind")
    return loaded.speaker


@torch.no_grad()
def speaker_log_probs(speaker: Speaker, graph: NavGraph, routes: Sequence[Route], headings: Sequence[float],
                      instructions: Sequence[str], features, batch_size: int = 256,
                      progress: bool = False) -> np.ndarray:
    """log p_S(instruction_i | route_i) (R,) float64 in nats, teacher-forced, dropout off;
    ``headings`` (R,) the start headings (radians), ``instructions`` (R,) the texts. The speaker
    reads a route as it reads a human path (:func:`~fgr2r.models.speaker.path_inputs`): its
    moves, then STOP, also for a route that ran out of steps."""
    was_training = speaker.training
    speaker.eval()
    env = PanoramicEnv(graph)
    out = np.empty(len(routes), dtype=np.float64)
    starts = range(0, len(routes), batch_size)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="speaker", leave=False)
    try:
        for s in starts:
            chunk = slice(s, s + batch_size)
            inputs = path_inputs(env, [r.viewpoints for r in routes[chunk]], list(headings[chunk]))
            ids = encode_instructions(list(instructions[chunk]), speaker.vocab, speaker.cfg.max_length)
            out[chunk] = speaker.log_prob(inputs, features, ids.to(features.device)).double().cpu().numpy()
    finally:
        speaker.train(was_training)
    return out


# ---------------------------------------------------------------------------------- combining
def combine_scores(speaker: np.ndarray, follower: np.ndarray, weight: float) -> tuple[np.ndarray, float, float]:
    """lambda S / sigma_S + (1 - lambda) F / sigma_F for every candidate of a split.

    ``speaker``, ``follower`` (R,) log-probabilities (nats) of all R candidates of the split; the
    sigmas are their population standard deviations over all R (``np.std``, as the official
    code). -> (scores (R,), sigma_S, sigma_F). A term with weight 0 is left out (its scores may
    be NaN: not computed); a term whose sigma is 0 is constant over the split and left out too.
    """
    follower = np.asarray(follower, dtype=np.float64)
    total = np.zeros_like(follower)
    sigmas = []
    for values, w in ((speaker, weight), (follower, 1.0 - weight)):
        values = np.asarray(values, dtype=np.float64)
        if w == 0:
            sigmas.append(math.nan)
            continue
        sigma = float(np.std(values))
        sigmas.append(sigma)
        if sigma > 0:
            total = total + (w / sigma) * values
    return total, sigmas[0], sigmas[1]


def choose(candidates: Sequence[Sequence[Route]], weight: float) -> tuple[list[int], float, float]:
    """Per instruction, the index of its best candidate under :func:`combine_scores` over all
    candidates of the split (the first of equals: the follower's best, as candidates come
    sorted). -> (indices, sigma_S, sigma_F)."""
    flat = [r for routes in candidates for r in routes]
    scores, sigma_s, sigma_f = combine_scores(np.array([r.speaker for r in flat]),
                                              np.array([r.follower for r in flat]), weight)
    chosen, start = [], 0
    for routes in candidates:
        if not routes:
            raise ValueError("an instruction has no candidate route")
        chosen.append(int(np.argmax(scores[start:start + len(routes)])))
        start += len(routes)
    return chosen, sigma_s, sigma_f


# ---------------------------------------------------------------------------------- physical traversal
def _walks(graph: NavGraph, src: np.ndarray, dst: np.ndarray) -> list[list[tuple[int, int]]]:
    """For each leg k, the hops ``(from, to)`` of the graph's shortest path src[k] -> dst[k]
    (global indices; none where they are equal), all legs advanced at once, one hop per pass."""
    legs: list[list[tuple[int, int]]] = [[] for _ in range(len(src))]
    cur = np.asarray(src, dtype=np.int64).copy()
    dst = np.asarray(dst, dtype=np.int64)
    while True:
        moving = np.flatnonzero(cur != dst)
        if not len(moving):
            return legs
        nxt = graph.next_hop(cur[moving], dst[moving])
        stuck = moving[nxt == cur[moving]]  # next_hop stays put only when dst is unreachable
        if len(stuck):
            k = int(stuck[0])
            raise ValueError(f"{graph.keys[cur[k]]} cannot reach {graph.keys[dst[k]]}")
        for k, v in zip(moving.tolist(), nxt.tolist()):
            legs[k].append((int(cur[k]), v))
        cur[moving] = nxt


def physical_traversal(graph: NavGraph, expanded: Sequence[SearchState], route: Route,
                       env: PanoramicEnv | None = None) -> list[list]:
    """The trajectory an agent physically walks to carry out its search and then ``route``.

    ``expanded``: the instruction's expanded states in expansion order (the root first, as
    :func:`search_with_expansions` gives them); ``route``: the chosen candidate. -> the
    leaderboard list ``[[viewpoint_id, heading, elevation], ...]`` (radians): each expanded state
    in turn, joined by shortest-path walks, then the walk to the route's end and its last state,
    then, if the route stopped, its STOP (a repeat of the last entry, as the environment records
    it). A walk's move faces the next viewpoint at elevation 0 (the environment's own move, from
    ``env``, a :class:`PanoramicEnv` of ``graph``, built when not given); consecutive identical
    entries collapse.
    """
    env = PanoramicEnv(graph) if env is None else env
    end = route.trajectory[-1]
    stops = [(s.viewpoint, float(s.heading), float(s.elevation)) for s in expanded]
    stops.append((int(route.viewpoints[-1]), float(end[1]), float(end[2])))
    legs = _walks(graph, np.array([v for v, _, _ in stops[:-1]], dtype=np.int64),
                  np.array([v for v, _, _ in stops[1:]], dtype=np.int64))
    hops = [h for leg in legs for h in leg]
    heading = elevation = np.zeros(0)
    if hops:
        # one environment step for every hop at once: the heading a move leaves the agent facing
        # comes from the simulator's table, bit for bit what the search's own moves recorded
        src = np.array([a for a, _ in hops], dtype=np.int64)
        dst = np.array([b for _, b in hops], dtype=np.int64)
        slot = np.argmax(graph.neighbours[src] == dst[:, None], axis=1)
        env.reset_arrays(src, np.full(len(src), -1), np.zeros(len(src)))
        moved = env.step(slot)
        heading, elevation = moved.heading, moved.elevation
    out: list[list] = []

    def visit(vp: int, h: float, e: float) -> None:
        entry = [graph.viewpoints[vp], float(h), float(e)]
        if not out or out[-1] != entry:
            out.append(entry)

    k = 0
    for i, (vp, h, e) in enumerate(stops):
        if i:
            for _, b in legs[i - 1]:
                visit(b, heading[k], elevation[k])
                k += 1
        visit(vp, h, e)  # at the state itself: turn to face as the search did there
    if route.stopped:
        out.append(list(out[-1]))
    return out


# ---------------------------------------------------------------------------------- evaluating
@dataclass
class PragmaticResult:
    """The chosen routes (or, with ``physical_traversal``, the physical traversals ending at
    them) scored as any evaluation (``result``), and how they were chosen: every instruction's
    candidates (best follower first), the index of the chosen one, the split's sigmas (nats) and
    ``extra`` (``oracle_sr``: the fraction of instructions with a successful candidate, where
    goals are known). Per instruction, in either mode: ``expanded`` the number of states its
    search expanded, ``traversal_length`` the length of its physical traversal and
    ``route_length`` that of its chosen route (metres)."""

    result: EvalResult
    config: PragmaticConfig
    candidates: dict[str, list[Route]]
    chosen: dict[str, int]
    sigma_speaker: float
    sigma_follower: float
    extra: dict[str, Any] = field(default_factory=dict)
    expanded: dict[str, int] = field(default_factory=dict)
    traversal_length: dict[str, float] = field(default_factory=dict)
    route_length: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        counts = [len(c) for c in self.candidates.values()]
        picked = np.array(list(self.chosen.values()))
        def finite(x: float) -> float | None:  # an unused term's sigma is NaN: null in JSON
            return None if math.isnan(x) else x

        def mean(values: dict) -> float | None:
            return float(np.mean(list(values.values()))) if values else None

        return {**dataclasses.asdict(self.config), "sigma_speaker": finite(self.sigma_speaker),
                "sigma_follower": finite(self.sigma_follower), "instructions": len(counts),
                "mean_candidates": float(np.mean(counts)) if counts else 0.0,
                "chose_follower_best": float(np.mean(picked == 0)) if len(picked) else 0.0,
                # metres; the traversal's is the leaderboard's TL with physical_traversal, the route's without
                "mean_expanded": mean(self.expanded), "mean_traversal_length": mean(self.traversal_length),
                "mean_route_length": mean(self.route_length), **self.extra}

    def save(self, out_dir: str | os.PathLike, with_candidates: bool = True) -> None:
        """The evaluation's files, plus ``pragmatic_<split>.json``: the settings, sigmas and, with
        ``with_candidates``, every candidate (viewpoint ids, scores) and the chosen index."""
        self.result.save(out_dir)
        out = {"summary": self.summary()}
        if with_candidates:
            out["candidates"] = {iid: {"chosen": self.chosen[iid], "expanded": self.expanded.get(iid),
                                       "traversal_length": self.traversal_length.get(iid),
                                       # the trajectory's first len(viewpoints) entries are the moves' viewpoints
                                       "routes": [{"path": [t[0] for t in r.trajectory[: len(r.viewpoints)]],
                                                   "follower": r.follower, "stopped": r.stopped,
                                                   "speaker": None if math.isnan(r.speaker) else r.speaker}
                                                  for r in routes]}
                                 for iid, routes in self.candidates.items()}
        path = Path(out_dir) / f"pragmatic_{self.result.split}.json"
        write_json(path, out, allow_nan=False)


def evaluate_pragmatic(agent: Agent, env, items: Sequence[EncodedEpisode], features, split: str,
                       speaker: Speaker | None, cfg: PragmaticConfig = PragmaticConfig(),
                       progress: bool = False) -> PragmaticResult:
    """Pragmatic inference on a split: search every instruction, rescore every candidate with
    ``speaker`` (may be None when ``cfg.weight`` is 0), choose with split-wide sigmas, score the
    chosen trajectories (the test split: trajectories only); with ``cfg.physical_traversal`` the
    scored trajectory is the instruction's :func:`physical_traversal` instead of the chosen
    route. ``env`` is the evaluation environment (only its graph is used)."""
    check_supported(agent)
    if cfg.needs_speaker and speaker is None:
        raise ValueError(f"pragmatic.weight={cfg.weight} needs a speaker (pragmatic.speaker); weight 0 is the "
                         "follower's search alone")
    graph = env.graph
    device = features.device
    chunks = range(0, len(items), cfg.batch_size)
    if progress:
        from tqdm import tqdm

        chunks = tqdm(chunks, desc=f"search {split}", leave=False)
    candidates: list[list[Route]] = []
    expanded: list[list[SearchState]] = []
    for start in chunks:
        batch = collate(items[start:start + cfg.batch_size], device)
        routes, states = search_with_expansions(agent, graph, batch, features, cfg.beam, cfg.search)
        candidates.extend(routes)
        expanded.extend(states)
    episodes = [it.episode for it in items]
    if speaker is not None:
        flat = [(r, ep) for routes, ep in zip(candidates, episodes) for r in routes]
        values = speaker_log_probs(speaker, graph, [r for r, _ in flat], [ep.heading for _, ep in flat],
                                   [ep.instruction for _, ep in flat], features, cfg.speaker_batch_size, progress)
        for (r, _), v in zip(flat, values):
            r.speaker = float(v)
    chosen, sigma_s, sigma_f = choose(candidates, cfg.weight)
    # the traversal is built in either mode: its length is reported beside the chosen route's
    walker = PanoramicEnv(graph)
    board, traversal_length, route_length = [], {}, {}
    for ep, routes, k, states in zip(episodes, candidates, chosen, expanded):
        route = routes[k]
        walked = physical_traversal(graph, states, route, walker)
        traversal_length[ep.instr_id] = path_length(graph, graph.indices(ep.scan, [t[0] for t in walked]))
        route_length[ep.instr_id] = path_length(graph, route.viewpoints)
        board.append({"instr_id": ep.instr_id, "trajectory": walked if cfg.physical_traversal else route.trajectory})
    extra = {}
    if any(ep.goal is None for ep in episodes):  # the test split: trajectories only, no scores
        result = EvalResult(split, {}, {}, board)
    else:
        vps = {e["instr_id"]: [step[0] for step in e["trajectory"]] for e in board}
        scored = score(graph, episodes, vps, f"<{split} pragmatic>")
        result = EvalResult(split, scored.summary, scored.per_episode, board)
        # the ceiling of any choice: some candidate of the instruction ends within success distance
        extra["oracle_sr"] = float(np.mean([any(success(navigation_error(graph, r.viewpoints, it.goal)) for r in c)
                                            for it, c in zip(items, candidates)])) if items else 0.0
    return PragmaticResult(result, cfg, {ep.instr_id: c for ep, c in zip(episodes, candidates)},
                           {ep.instr_id: k for ep, k in zip(episodes, chosen)}, sigma_s, sigma_f, extra,
                           {ep.instr_id: len(x) for ep, x in zip(episodes, expanded)}, traversal_length, route_length)


# ---------------------------------------------------------------------------------- the command line
@dataclass(frozen=True)
class PragmaticOptions:
    """The ``pragmatic`` group of ``python -m fgr2r.eval``: the speaker checkpoint, the settings,
    and whether every candidate is written out."""

    config: PragmaticConfig
    speaker: str | None = None  # a speaker checkpoint; None only with weight 0
    save_candidates: bool = True

    def __post_init__(self):
        if self.config.needs_speaker and self.speaker is None:
            raise ValueError(f"pragmatic.weight={self.config.weight} needs pragmatic.speaker (a speaker checkpoint); "
                             "pragmatic.weight=0 searches with the follower alone")

    @classmethod
    def from_group(cls, group) -> PragmaticOptions | None:
        """From the config group (a mapping); None when the mode is off: ``enabled`` false and
        no ``speaker``. Bad values fail here, before anything is loaded."""
        group = dict(group)
        speaker = group.pop("speaker", None)
        enabled = group.pop("enabled", False)
        save = group.pop("save_candidates", True)
        if not enabled and speaker is None:
            return None
        known = {f.name for f in dataclasses.fields(PragmaticConfig)}
        unknown = sorted(set(group) - known)
        if unknown:
            raise ValueError(f"unknown key pragmatic.{unknown[0]}; known: enabled, speaker, save_candidates, "
                             f"{', '.join(sorted(known))}")
        return cls(PragmaticConfig(**group), None if speaker is None else str(speaker), bool(save))

    def folder_suffix(self) -> str:
        c = self.config
        # the two modes write different trajectories and metrics: never into the same folder
        return f"_pragmatic_{c.search}_beam{c.beam}_weight{c.weight:g}" + ("_physical" if c.physical_traversal else "")

    def load(self, exp) -> Speaker | None:
        """Check the experiment's agent and load the speaker against it (None without one)."""
        check_supported(exp.agent)
        if self.speaker is None:
            return None
        return load_pragmatic_speaker(self.speaker, exp.vocab, exp.features,
                                      OmegaConf.select(exp.cfg, "features.kind", default=None), exp.device)

    def run(self, exp, env, split: str, speaker: Speaker | None, out_dir: str | os.PathLike,
            progress: bool = False) -> EvalResult:
        """Evaluate one of the experiment's splits and write its files into ``out_dir``."""
        result = evaluate_pragmatic(exp.agent, env, exp.eval_items[split], exp.features, split, speaker,
                                    self.config, progress)
        result.save(out_dir, self.save_candidates)
        return result.result
