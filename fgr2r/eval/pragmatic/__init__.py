"""Pragmatic inference (Speaker-Follower, Fried et al. 2018): search, rescore with the speaker, choose.

An evaluation mode beside the greedy rollout of :mod:`fgr2r.eval.evaluate`, never the default
(Speaker-Follower's ``tasks/R2R/rational_follower.py``):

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

The modules: :mod:`~fgr2r.eval.pragmatic.config` (:class:`PragmaticConfig`),
:mod:`~fgr2r.eval.pragmatic.search` (the two searches and their candidates),
:mod:`~fgr2r.eval.pragmatic.rescore` (the speaker's scores and the choice),
:mod:`~fgr2r.eval.pragmatic.traversal` (the physical traversal) and
:mod:`~fgr2r.eval.pragmatic.evaluate` (a split's evaluation, its files and the command line's
options). Every public name is importable from ``fgr2r.eval.pragmatic`` itself.
"""

from fgr2r.eval.pragmatic.config import SEARCHES, PragmaticConfig
from fgr2r.eval.pragmatic.evaluate import (
    PragmaticOptions,
    PragmaticResult,
    evaluate_pragmatic,
)
from fgr2r.eval.pragmatic.rescore import (
    check_speaker,
    choose,
    combine_scores,
    load_pragmatic_speaker,
    speaker_log_probs,
)
from fgr2r.eval.pragmatic.search import (
    Route,
    SearchState,
    check_supported,
    search_routes,
    search_with_expansions,
)
from fgr2r.eval.pragmatic.traversal import physical_traversal

__all__ = [
    "SEARCHES", "PragmaticConfig", "PragmaticOptions", "PragmaticResult", "Route", "SearchState",
    "check_speaker", "check_supported", "choose", "combine_scores", "evaluate_pragmatic",
    "load_pragmatic_speaker", "physical_traversal", "search_routes", "search_with_expansions",
    "speaker_log_probs",
]
