"""Pragmatic inference (Speaker-Follower): the follower's search, the speaker's rescoring, the
split-wide combination, the errors, the command line.

Followers and speakers are tiny and untrained: their scores are arbitrary but fixed, which is all
the search and the combination need. Model tests run on a few real val_seen episodes; the
command-line test trains a tiny follower and speaker for a few updates on the synthetic world.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from agent_fixtures import TINY, tiny_experiment
from omegaconf import OmegaConf

from fgr2r.agents.base import Agent
from fgr2r.agents.batch import collate
from fgr2r.agents.registry import build_backbone
from fgr2r.data.graph import NavGraph, ScanData
from fgr2r.data.views import nearest_view
from fgr2r.errors import DataError
from fgr2r.eval.evaluate import evaluate
from fgr2r.eval.pragmatic import (
    PragmaticConfig,
    PragmaticOptions,
    Route,
    SearchState,
    check_supported,
    choose,
    combine_scores,
    evaluate_pragmatic,
    load_pragmatic_speaker,
    physical_traversal,
    search_routes,
    search_with_expansions,
)
from fgr2r.models.speaker import (
    SPECIALS,
    Speaker,
    SpeakerConfig,
    encode_instructions,
    path_inputs,
)
from fgr2r.models.subinstr import SubInstructionConfig
from fgr2r.sim.panoramic import PanoramicEnv
from fgr2r.text.tokenizer import Vocab
from fgr2r.train.speaker import save_speaker


def _experiment(root, tmp_path_factory, agent="speaker_follower", subinstr=False, episodes=8):
    _, exp = tiny_experiment(root, agent, subinstr, tmp_path_factory.mktemp("run"), episodes=episodes)
    exp.agent.eval()
    return exp


@pytest.fixture(scope="module")
def sf(real_root, tmp_path_factory):
    """A tiny untrained Speaker-Follower on 8 val_seen episodes."""
    return _experiment(real_root, tmp_path_factory)


@pytest.fixture(scope="module")
def sf_sub(real_root, tmp_path_factory):
    """The same with the sub-instruction module, its threshold set to the median p_shift of a
    greedy rollout so that some steps shift and some do not."""
    exp = _experiment(real_root, tmp_path_factory, subinstr=True)
    _split_shifts(exp)
    return exp


def _split_shifts(exp):
    roll = exp.agent.rollout(exp.make_env(), collate(exp.eval_items["val_seen"], exp.device), exp.features,
                             feedback="argmax",
                             record=True)
    probs = np.concatenate([r["shift_prob"][r["shift_valid"]] for r in roll.steps])
    mod = exp.agent.subinstr
    mod.cfg = dataclasses.replace(mod.cfg, threshold=float(np.median(probs)))


def _tiny_speaker(vocab: Vocab, feature_dim: int, device="cpu", seed: int = 0) -> Speaker:
    """An untrained speaker knowing the follower's words (its own specials add <BOS>)."""
    torch.manual_seed(seed)
    words = [w for w in vocab.words if w not in vocab.specials]
    # packed: a route's score must not depend on the routes scored beside it (the official
    # padding=read lets the bi-LSTMs read a shorter path's padding, so it would)
    cfg = SpeakerConfig(word_embedding=16, hidden=32, dropout=0.0, feature_dropout=0.0, angle_repeat=4,
                        padding="packed")
    return Speaker(cfg, Vocab(list(SPECIALS) + words, SPECIALS), feature_dim).eval().to(device)


# ---------------------------------------------------------------------------------- the search
@pytest.mark.realdata
@pytest.mark.parametrize("agent,subinstr", [("speaker_follower", False), ("speaker_follower", True),
                                            ("envdrop", False), ("selfmonitor", False)])
def test_beam_one_without_the_speaker_is_the_greedy_rollout(real_root, tmp_path_factory, agent, subinstr):
    exp = _experiment(real_root, tmp_path_factory, agent, subinstr)
    if subinstr:
        _split_shifts(exp)
    env, items = exp.make_env(), exp.eval_items["val_seen"]
    greedy = evaluate(exp.agent, env, items, exp.features, "val_seen", feedback="argmax")
    if subinstr:  # the pointer really moved, so following it inside the beam is tested
        assert any(s["shift"] for steps in greedy.steps.values() for s in steps)
    beam = evaluate_pragmatic(exp.agent, env, items, exp.features, "val_seen", None,
                              PragmaticConfig(beam=1, weight=0.0, search="beam"))
    assert beam.result.trajectories == greedy.trajectories  # viewpoints, headings and elevations alike
    assert beam.result.metrics == greedy.metrics
    assert all(len(c) == 1 for c in beam.candidates.values())
    for iid, (route,) in beam.candidates.items():  # each step read the sub-instruction the rollout read
        assert route.pointers == [s.get("pointer", 0) for s in greedy.steps[iid]]
    # nothing but the greedy route is expanded, so walking the search is walking the greedy route
    walked = evaluate_pragmatic(exp.agent, env, items, exp.features, "val_seen", None,
                                PragmaticConfig(beam=1, weight=0.0, search="beam", physical_traversal=True))
    assert walked.result.trajectories == greedy.trajectories
    assert walked.result.metrics == greedy.metrics


def _replay(graph, route: Route, start: int, heading: float):
    """The leaderboard trajectory the environment records for the route's actions."""
    env = PanoramicEnv(graph)
    env.reset_arrays(np.array([start]), np.array([-1]), np.array([heading]))
    for a in route.actions:
        env.step(np.array([a]))
    return env.trajectories()[0]


@pytest.mark.realdata
@pytest.mark.parametrize("search", ["state_factored", "beam"])
@pytest.mark.parametrize("fixture", ["sf", "sf_sub"])
def test_every_route_is_a_connected_walk_from_the_start(request, fixture, search):
    exp = request.getfixturevalue(fixture)
    items, graph, beam = exp.eval_items["val_seen"], exp.graph, 6
    max_steps = exp.agent.backbone.max_steps
    routes = search_routes(exp.agent, graph, collate(items, exp.device), exp.features, beam, search)
    assert len(routes) == len(items)
    for item, cands in zip(items, routes):
        assert 1 <= len(cands) <= beam
        scores = [r.follower for r in cands]
        assert scores == sorted(scores, reverse=True) and all(s < 0 for s in scores)
        for r in cands:
            assert r.viewpoints[0] == item.start
            assert all(graph.are_adjacent(a, b) for a, b in zip(r.viewpoints, r.viewpoints[1:]))
            assert r.stopped == (r.actions[-1] == -1)
            assert len(r.actions) <= max_steps and (r.stopped or len(r.actions) == max_steps)
            assert len(r.viewpoints) == len(r.actions) + (0 if r.stopped else 1)
            assert r.trajectory == _replay(graph, r, item.start, item.episode.heading)
        if search == "state_factored":  # one candidate per end state: viewpoint and view faced
            ends = [(r.viewpoints[-1], int(nearest_view(r.trajectory[-1][1], r.trajectory[-1][2]))) for r in cands]
            assert len(set(ends)) == len(ends)
    assert max(len(c) for c in routes) == beam  # the searches did fill their beams


def _teacher_forced(exp, item, actions) -> tuple[float, int]:
    """log pi(route) by running the follower along the route's actions, one step at a time, the
    sub-instruction pointer moving as at evaluation. -> (log-prob, pointer moves)."""
    bb, mod = exp.agent.backbone, exp.agent.subinstr
    batch = collate([item], exp.device)
    env = PanoramicEnv(exp.graph)
    obs = env.reset_arrays(batch.start, batch.goal, batch.heading)
    text, state = bb.encode(batch)
    pointer = torch.zeros(1, dtype=torch.long, device=exp.device)
    total, moves = 0.0, 0
    for slot in actions:
        inp = bb.observe(obs, exp.features)
        out = bb.step(text, text.mask if mod is None else mod.word_mask(batch.spans, pointer, batch.sub_count, batch.eos), inp, state)
        columns = [k for k in range(inp.valid.shape[1]) if inp.valid[0, k]
                   and bb.env_actions(torch.tensor([k]), inp, obs)[0] == slot]
        assert len(columns) == 1
        action = torch.tensor(columns, device=exp.device)
        total += float(torch.log_softmax(out.logits, -1)[0, columns[0]])
        if mod is not None:
            p = torch.sigmoid(mod(out.h, out.c, bb.chosen_visual(out, inp, action), out.attended, pointer,
                                  batch.sub_count))
            k = int(pointer)
            if float(p) > mod.cfg.threshold and k < int(batch.sub_count[0]) - 1 and batch.sub_ends[0, k] >= 0:
                pointer = pointer + 1
                moves += 1
        state = bb.commit(out, inp, action)
        obs = env.step(np.array([slot]))
    return total, moves


@pytest.mark.realdata
@pytest.mark.parametrize("fixture", ["sf", "sf_sub"])
def test_a_routes_follower_score_is_its_teacher_forced_log_prob(request, fixture):
    exp = request.getfixturevalue(fixture)
    items = exp.eval_items["val_seen"][:4]
    routes = search_routes(exp.agent, exp.graph, collate(items, exp.device), exp.features, 5)
    moves = 0
    with torch.no_grad():
        for item, cands in zip(items, routes):
            for r in cands:
                expected, m = _teacher_forced(exp, item, r.actions)
                assert r.follower == pytest.approx(expected, abs=1e-4)
                moves += m
    if fixture == "sf_sub":
        assert moves > 0  # some routes shifted: their scores read the next sub-instruction


# ---------------------------------------------------------------------------------- physical traversal
def _state(graph, scan, entry) -> tuple[int, float, float]:
    return graph.index(scan, entry[0]), float(entry[1]), float(entry[2])


def _is_subsequence(needles, haystack) -> bool:
    it = iter(haystack)
    return all(any(n == h for h in it) for n in needles)


@pytest.mark.realdata
@pytest.mark.parametrize("search", ["state_factored", "beam"])
@pytest.mark.parametrize("fixture", ["sf", "sf_sub"])
def test_the_search_records_what_it_expanded_in_order(request, fixture, search):
    exp = request.getfixturevalue(fixture)
    items, graph, beam = exp.eval_items["val_seen"], exp.graph, 5
    batch = collate(items, exp.device)
    routes, expanded = search_with_expansions(exp.agent, graph, batch, exp.features, beam, search)
    assert routes == search_routes(exp.agent, graph, batch, exp.features, beam, search)  # recording changes nothing
    assert len(expanded) == len(items)
    for item, cands, states in zip(items, routes, expanded):
        scan = item.episode.scan
        order = [(s.viewpoint, s.heading, s.elevation) for s in states]
        assert order[0] == _state(graph, scan, cands[0].trajectory[0])  # the root first: the start state
        assert states[0].round == 0 and states[0].score == 0.0 and all(s.round > 0 for s in states[1:])
        # round by round, and within a round best first (both searches take a round's routes best first)
        assert [(-s.round, s.score) for s in states] == sorted([(-s.round, s.score) for s in states], reverse=True)
        assert len({s.round for s in states}) == states[-1].round + 1  # the instruction took part in every round
        assert all(s.score < 0 for s in states[1:])
        for r in cands:
            # a route grows only from expanded routes: all its states but the last were expanded, in its order
            assert _is_subsequence([_state(graph, scan, t) for t in r.trajectory[:-1]], order)
        if search == "state_factored" and fixture == "sf":  # without a pointer, each (viewpoint, view) once
            views = [(s.viewpoint, int(nearest_view(s.heading, s.elevation))) for s in states]
            assert len(set(views)) == len(views)
    # the search did look beyond its candidates' own states somewhere
    assert any(len(states) > len({(t[0], t[1]) for r in cands for t in r.trajectory[:-1]})
               for cands, states in zip(routes, expanded))


def _line_graph() -> NavGraph:
    """A -- B -- C on the x axis, D one metre north of B (+y), edges A-B, B-C, B-D."""
    adj = np.zeros((4, 4), dtype=bool)
    for i, j in ((0, 1), (1, 2), (1, 3)):
        adj[i, j] = adj[j, i] = True
    scan = ScanData("toy", ["A", "B", "C", "D"], np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 1, 0]]),
                    np.zeros(4), adj, adj.copy(), "<toy>")
    return NavGraph([scan])


def test_the_physical_traversal_of_a_small_graph_by_hand():
    graph = _line_graph()
    a, b, c, d = range(4)
    east, west, north, south = math.pi / 2, 3 * math.pi / 2, 0.0, math.pi  # MatterSim: from +y, clockwise
    expanded = [SearchState(a, 0.3, 0.1, 0, 0.0), SearchState(c, east, 0.0, 1, -0.5),
                SearchState(d, north, 0.0, 1, -0.7)]
    route = Route([a, b], [0, -1], [["A", 0.3, 0.1], ["B", east, 0.0], ["B", east, 0.0]], follower=-1.0, stopped=True)
    walked = physical_traversal(graph, expanded, route)
    expected = [["A", 0.3, 0.1],
                ["B", east, 0.0], ["C", east, 0.0],  # walk to C, already facing as the state does
                ["B", west, 0.0], ["D", north, 0.0],  # back through B, then north to D
                ["B", south, 0.0], ["B", east, 0.0],  # to the route's end, turning to its last heading
                ["B", east, 0.0]]  # its STOP, as the environment records it
    assert [t[0] for t in walked] == [t[0] for t in expected]
    np.testing.assert_allclose([t[1:] for t in walked], [t[1:] for t in expected], atol=1e-12)
    # a route that ran out of steps ends without a STOP repeat, and an unexpanded end is walked to
    ran_out = Route([a, b, d], [0, 1], [["A", 0.3, 0.1], ["B", east, 0.0], ["D", north, 0.0]], -1.0, stopped=False)
    assert [t[0] for t in physical_traversal(graph, expanded[:1], ran_out)] == ["A", "B", "D"]


@pytest.mark.realdata
@pytest.mark.parametrize("search", ["state_factored", "beam"])
@pytest.mark.parametrize("fixture", ["sf", "sf_sub"])
def test_the_physical_traversal_walks_every_expanded_state_to_the_chosen_end(request, fixture, search, tmp_path):
    exp = request.getfixturevalue(fixture)
    items, graph, env = exp.eval_items["val_seen"], exp.graph, exp.make_env()
    speaker = _tiny_speaker(exp.vocab, exp.features.dim, exp.device)
    cfg = PragmaticConfig(beam=4, weight=0.95, search=search)
    route_mode = evaluate_pragmatic(exp.agent, env, items, exp.features, "val_seen", speaker, cfg)
    walk_mode = evaluate_pragmatic(exp.agent, env, items, exp.features, "val_seen", speaker,
                                   dataclasses.replace(cfg, physical_traversal=True))
    # the same search and the same choice: only the reported trajectory differs
    assert walk_mode.candidates == route_mode.candidates and walk_mode.chosen == route_mode.chosen
    routes, expanded = search_with_expansions(exp.agent, graph, collate(items, exp.device), exp.features, 4, search)
    board = {e["instr_id"]: e["trajectory"] for e in walk_mode.result.trajectories}
    grew = 0
    for item, cands, states in zip(items, routes, expanded):
        ep = item.episode
        unscored = [dataclasses.replace(r, speaker=0.0) for r in walk_mode.candidates[ep.instr_id]]
        assert [dataclasses.replace(r, speaker=0.0) for r in cands] == unscored  # the same search
        chosen = cands[walk_mode.chosen[ep.instr_id]]
        walk = board[ep.instr_id]
        vps = [graph.index(ep.scan, t[0]) for t in walk]
        assert vps[0] == item.start and vps[-1] == chosen.viewpoints[-1]
        for k in range(1, len(vps)):  # a connected walk: stay, or move to a neighbour facing it, level
            if vps[k] != vps[k - 1]:
                assert graph.are_adjacent(vps[k - 1], vps[k])
                assert walk[k][1] == pytest.approx(float(graph.heading(vps[k - 1], vps[k])), abs=1e-9)
                assert walk[k][2] == 0.0
        body = walk[:-1] if chosen.stopped else walk
        assert all(x != y for x, y in itertools.pairwise(body))  # duplicates collapsed, but the STOP
        assert walk[-1] == chosen.trajectory[-1] and (not chosen.stopped or walk[-2] == walk[-1])
        entries = [_state(graph, ep.scan, t) for t in walk]
        assert _is_subsequence([(s.viewpoint, s.heading, s.elevation) for s in states], entries)
        # PL: the shortest paths between consecutive expanded viewpoints, then to the chosen end
        stops = [s.viewpoint for s in states] + [chosen.viewpoints[-1]]
        expected_pl = sum(graph.distance(x, y) for x, y in itertools.pairwise(stops))
        assert walk_mode.result.per_episode[ep.instr_id]["pl"] == pytest.approx(expected_pl, rel=1e-9)
        assert walk_mode.traversal_length[ep.instr_id] == pytest.approx(expected_pl, rel=1e-9)
        assert route_mode.traversal_length[ep.instr_id] == pytest.approx(expected_pl, rel=1e-9)
        assert walk_mode.expanded[ep.instr_id] == len(states)
        # NE and SR: the chosen route's end, whichever mode
        by_route, by_walk = route_mode.result.per_episode[ep.instr_id], walk_mode.result.per_episode[ep.instr_id]
        assert by_walk["ne"] == by_route["ne"] == graph.distance(chosen.viewpoints[-1], item.goal)
        assert by_walk["sr"] == by_route["sr"]
        assert by_route["pl"] == pytest.approx(route_mode.route_length[ep.instr_id])
        assert by_walk["pl"] >= by_route["pl"] - 1e-9
        grew += by_walk["pl"] > by_route["pl"] + 1e-6
    assert grew > 0  # the search walked farther than the chosen route somewhere
    assert walk_mode.result.metrics["ne"] == route_mode.result.metrics["ne"]
    assert walk_mode.result.metrics["sr"] == route_mode.result.metrics["sr"]
    walk_mode.save(tmp_path)
    saved = json.loads((tmp_path / "pragmatic_val_seen.json").read_text())
    summary = saved["summary"]
    assert summary["physical_traversal"] is True
    assert summary["mean_traversal_length"] == pytest.approx(walk_mode.result.metrics["pl"])
    assert summary["mean_route_length"] == pytest.approx(route_mode.result.metrics["pl"])
    assert route_mode.summary()["mean_traversal_length"] == pytest.approx(summary["mean_traversal_length"])
    for iid, entry in saved["candidates"].items():  # the chosen route itself stays recorded
        chosen = walk_mode.candidates[iid][walk_mode.chosen[iid]]
        assert entry["routes"][entry["chosen"]]["path"] == [graph.viewpoints[v] for v in chosen.viewpoints]
        assert entry["traversal_length"] == pytest.approx(walk_mode.result.per_episode[iid]["pl"])


# ---------------------------------------------------------------------------------- the speaker
@pytest.mark.realdata
def test_weight_one_chooses_the_route_the_speaker_likes_best(sf):
    items, graph = sf.eval_items["val_seen"], sf.graph
    speaker = _tiny_speaker(sf.vocab, sf.features.dim, sf.device)
    prag = evaluate_pragmatic(sf.agent, sf.make_env(), items, sf.features, "val_seen", speaker,
                              PragmaticConfig(beam=5, weight=1.0))
    differs = 0
    board = {e["instr_id"]: e["trajectory"] for e in prag.result.trajectories}
    with torch.no_grad():
        for item in items:
            ep = item.episode
            cands = prag.candidates[ep.instr_id]
            direct = [float(speaker.log_prob(path_inputs(graph, [r.viewpoints], [ep.heading]), sf.features,
                                             encode_instructions([ep.instruction], speaker.vocab))[0]) for r in cands]
            np.testing.assert_allclose([r.speaker for r in cands], direct, atol=1e-4)
            assert prag.chosen[ep.instr_id] == int(np.argmax(direct))
            assert board[ep.instr_id] == cands[prag.chosen[ep.instr_id]].trajectory
            differs += prag.chosen[ep.instr_id] != 0
    assert differs > 0  # the speaker overruled the follower's best somewhere
    reached = [any(graph.distance(r.viewpoints[-1], it.goal) < 3.0 for r in prag.candidates[it.episode.instr_id])
               for it in items]
    assert prag.extra["oracle_sr"] == pytest.approx(np.mean(reached))
    assert prag.extra["oracle_sr"] >= prag.result.metrics["sr"]


@pytest.mark.realdata
def test_weight_zero_keeps_the_followers_best_route_with_or_without_a_speaker(sf):
    items, env = sf.eval_items["val_seen"], sf.make_env()
    cfg = PragmaticConfig(beam=4, weight=0.0)
    alone = evaluate_pragmatic(sf.agent, env, items, sf.features, "val_seen", None, cfg)
    speaker = _tiny_speaker(sf.vocab, sf.features.dim, sf.device)
    heard = evaluate_pragmatic(sf.agent, env, items, sf.features, "val_seen", speaker, cfg)
    assert set(alone.chosen.values()) == {0} and heard.chosen == alone.chosen
    assert heard.result.trajectories == alone.result.trajectories
    assert all(math.isnan(r.speaker) for c in alone.candidates.values() for r in c)
    assert not any(math.isnan(r.speaker) for c in heard.candidates.values() for r in c)


@pytest.mark.realdata
def test_the_saved_candidates_are_strict_json_without_a_speaker(sf, tmp_path):
    import json

    cfg = PragmaticConfig(beam=2, weight=0.0)
    alone = evaluate_pragmatic(sf.agent, sf.make_env(), sf.eval_items["val_seen"], sf.features, "val_seen", None, cfg)
    alone.save(tmp_path)
    text = (tmp_path / "pragmatic_val_seen.json").read_text()
    saved = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert saved["summary"]["sigma_speaker"] is None and saved["summary"]["sigma_follower"] > 0
    routes = [r for c in saved["candidates"].values() for r in c["routes"]]
    assert routes and all(r["speaker"] is None for r in routes)


# ---------------------------------------------------------------------------------- combining
def _std(xs):
    mean = sum(xs) / len(xs)
    return math.sqrt(sum((x - mean) ** 2 for x in xs) / len(xs))


def _scored(speaker: float, follower: float) -> Route:
    """A one-step route that only carries its two scores."""
    return Route([0], [-1], [["vp", 0.0, 0.0]], follower=follower, stopped=True, speaker=speaker)


def test_the_combination_divides_by_standard_deviations_over_the_whole_split():
    s = [-12.0, -14.0, -19.0, -40.0, -60.0, -90.0]
    f = [-4.0, -4.0, -3.0, -1.0, -2.0, -4.0]
    for w in (0.95, 0.5):
        scores, sigma_s, sigma_f = combine_scores(np.array(s), np.array(f), w)
        assert sigma_s == pytest.approx(_std(s)) and sigma_f == pytest.approx(_std(f))
        expected = [w * a / _std(s) + (1 - w) * b / _std(f) for a, b in zip(s, f)]
        np.testing.assert_allclose(scores, expected, rtol=1e-12)
    cands = [[_scored(a, b) for a, b in zip(s[:3], f[:3])], [_scored(a, b) for a, b in zip(s[3:], f[3:])]]
    chosen, _, _ = choose(cands, 0.5)
    # by hand, split-wide sigmas: the first instruction's third route wins (-1.635 against -1.944
    # and -1.980); with the first instruction's own sigmas its first route would
    assert chosen == [2, 0]
    own = [0.5 * a / _std(s[:3]) + 0.5 * b / _std(f[:3]) for a, b in zip(s[:3], f[:3])]
    assert int(np.argmax(own)) == 0
    assert choose(cands, 1.0)[0] == [0, 0]  # the speaker's best: -12 and -40
    assert choose(cands, 0.0)[0] == [2, 0]  # the follower's best: -3 and -1


def test_a_constant_score_drops_out_and_ties_keep_the_followers_order():
    cands = [[_scored(-5.0, -1.0), _scored(-5.0, -2.0)], [_scored(-5.0, -0.5)]]
    chosen, sigma_s, _ = choose(cands, 0.95)  # every speaker score equal: sigma_S = 0, the follower decides
    assert sigma_s == 0.0 and chosen == [0, 0]
    assert choose(cands, 1.0)[0] == [0, 0]


# ---------------------------------------------------------------------------------- errors
def test_bad_settings_are_one_line_errors_naming_the_key():
    cases = [({"beam": 0}, "field 'pragmatic.beam': got 0; expected an integer >= 1"),
             ({"beam": 2.5}, "field 'pragmatic.beam': got 2.5; expected an integer >= 1"),
             ({"weight": 1.5}, r"field 'pragmatic.weight': got 1.5; expected a number in \[0, 1\]"),
             ({"weight": -0.1}, r"field 'pragmatic.weight': got -0.1; expected a number in \[0, 1\]"),
             ({"search": "astar"}, "field 'pragmatic.search': got astar; expected one of state_factored, beam"),
             ({"batch_size": 0}, "field 'pragmatic.batch_size': got 0; expected an integer >= 1"),
             ({"physical_traversal": "yes"}, "field 'pragmatic.physical_traversal': got yes; expected true or false")]
    for kwargs, message in cases:
        with pytest.raises(ValueError, match=message) as err:
            PragmaticConfig(**kwargs)
        assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="pragmatic.weight=0.95 needs pragmatic.speaker"):
        PragmaticOptions(PragmaticConfig())
    with pytest.raises(ValueError, match="unknown key pragmatic.beams"):
        PragmaticOptions.from_group({"enabled": True, "beams": 4})
    assert PragmaticOptions.from_group({"enabled": False, "speaker": None, "beam": 4}) is None  # off by default
    on = PragmaticOptions.from_group({"speaker": "s.pt", "beam": 4, "weight": 0.5})  # a speaker turns it on
    assert on.config == PragmaticConfig(beam=4, weight=0.5) and on.speaker == "s.pt"


def test_physical_traversal_is_off_by_default_and_writes_to_its_own_folder():
    from fgr2r.run.config import compose

    group = OmegaConf.to_container(compose(["ckpt=x.pt"], config_name="eval").pragmatic)
    assert group["physical_traversal"] is False
    routes = PragmaticOptions.from_group({**group, "weight": 0.0, "enabled": True})
    walks = PragmaticOptions.from_group({**group, "weight": 0.0, "enabled": True, "physical_traversal": True})
    assert routes.config.physical_traversal is False and walks.config.physical_traversal is True
    assert routes.folder_suffix() == "_pragmatic_state_factored_beam40_weight0"
    assert walks.folder_suffix() == "_pragmatic_state_factored_beam40_weight0_physical"


def test_backbones_the_search_cannot_drive_are_refused():
    seq2seq = Agent(build_backbone("seq2seq", {"hidden": 8, "word_embedding": 4, "action_embedding": 4}, 10, 6, False))
    with pytest.raises(ValueError, match="pragmatic inference searches panoramic routes; Seq2Seq uses the "
                                         "'lowlevel' action space"):
        check_supported(seq2seq)
    with pytest.raises(ValueError, match="panoramic routes"):
        evaluate_pragmatic(seq2seq, None, [], None, "val_seen", None, PragmaticConfig(weight=0.0))
    bb = build_backbone("speaker_follower", {"hidden": 8, "word_embedding": 4, "attention": 4, "scoring": 4}, 10, 6, True)
    reread = Agent(bb, SubInstructionConfig(hidden=8, count_embedding=4, reread_on_backtrack=True))
    with pytest.raises(ValueError, match="reread_on_backtrack=true is not supported"):
        check_supported(reread)


@pytest.mark.realdata
def test_speaker_checkpoints_that_do_not_fit_name_the_file_and_field(sf, tmp_path):
    good = _tiny_speaker(sf.vocab, sf.features.dim)
    config = OmegaConf.create({"features": {"kind": "objects"}})
    path = save_speaker(tmp_path / "good.pt", good, config, [])
    assert load_pragmatic_speaker(path, sf.vocab, sf.features, "objects").vocab.words == good.vocab.words
    cases = [
        (tmp_path / "missing.pt", r"missing.pt: no such speaker checkpoint \(pragmatic.speaker\)"),
        (save_speaker(tmp_path / "words.pt", _tiny_speaker(Vocab(["<PAD>", "<UNK>", "<EOS>", "walk", "zebra"]),
                                                           sf.features.dim), config, []),
         (r"words.pt: field 'vocab': the speaker's vocabulary does not match the follower's: speaker-only words 1 "
          r"\(e.g. 'zebra'\), follower-only words \d+")),
        (save_speaker(tmp_path / "dim.pt", _tiny_speaker(sf.vocab, sf.features.dim + 3), config, []),
         (f"dim.pt: field 'feature_dim': the speaker reads {sf.features.dim + 3}-dim view features, the "
          f"follower's are {sf.features.dim}-dim")),
        (save_speaker(tmp_path / "kind.pt", good, OmegaConf.create({"features": {"kind": "random"}}), []),
         ("kind.pt: field 'config.features.kind': the speaker was trained on 'random' view features, the "
          "follower on 'objects'")),
    ]
    for file, message in cases:
        with pytest.raises(DataError, match=message) as err:
            load_pragmatic_speaker(file, sf.vocab, sf.features, "objects")
        assert "\n" not in str(err.value)


# ---------------------------------------------------------------------------------- the command line
@pytest.fixture(scope="module")
def synthetic_runs(tmp_path_factory):
    """A follower and a speaker trained for a few updates on the synthetic world (same words,
    same 8-dim random features)."""
    from fgr2r.run.config import compose
    from fgr2r.train.speaker import train_speaker
    from fgr2r.train.trainer import train

    def quiet(*_):
        pass

    follower_dir, speaker_dir = tmp_path_factory.mktemp("follower"), tmp_path_factory.mktemp("speaker")
    common = ["data.source=synthetic", "features=random", "features.dim=8", "progress=false", "tensorboard=false"]
    train(compose(["agent=speaker_follower", "iterations=2", "batch_size=8", "data.max_eval_episodes=4",
                   f"run_dir={follower_dir}", *common, *TINY["speaker_follower"]]), log=quiet)
    overrides = [f"run_dir={speaker_dir}", "iterations=2", "batch_size=8", "eval_every=2", "max_eval_paths=4",
                 "speaker.hidden=16", "speaker.word_embedding=8", "speaker.angle_repeat=2", *common]
    train_speaker(compose(overrides, config_name="speaker"), overrides, log=quiet)
    return follower_dir / "checkpoints" / "best_val_unseen_sr.pt", speaker_dir / "checkpoints" / "last.pt"


def _eval_command(*overrides):
    return subprocess.run([sys.executable, "-m", "fgr2r.eval", *overrides, "progress=false", "device=cpu"],
                          capture_output=True, text=True, timeout=300, check=False)


def test_the_eval_command_runs_pragmatic_inference_as_a_separate_mode(synthetic_runs, tmp_path):
    follower, speaker = synthetic_runs
    out = tmp_path / "out"
    done = _eval_command(f"ckpt={follower}", "split=val_unseen", f"pragmatic.speaker={speaker}", "pragmatic.beam=3",
                         "pragmatic.weight=0.95", f"out_dir={out}")
    assert done.returncode == 0, done.stderr
    assert "val_unseen" in done.stdout
    board = {e["instr_id"]: e["trajectory"] for e in json.loads((out / "trajectories_val_unseen.json").read_text())}
    metrics = json.loads((out / "metrics_val_unseen.json").read_text())
    prag = json.loads((out / "pragmatic_val_unseen.json").read_text())
    assert prag["summary"]["beam"] == 3 and prag["summary"]["weight"] == 0.95
    assert prag["summary"]["search"] == "state_factored" and prag["summary"]["sigma_speaker"] > 0
    assert metrics["n"] == len(board) == len(prag["candidates"]) > 0
    for iid, entry in prag["candidates"].items():
        assert 1 <= len(entry["routes"]) <= 3
        chosen = entry["routes"][entry["chosen"]]
        assert [step[0] for step in board[iid]][: len(chosen["path"])] == chosen["path"]
        assert not math.isnan(chosen["speaker"])


def test_the_eval_command_writes_the_physical_traversal_into_its_own_folder(synthetic_runs):
    follower, speaker = synthetic_runs
    done = _eval_command(f"ckpt={follower}", "split=val_unseen", f"pragmatic.speaker={speaker}", "pragmatic.beam=3",
                         "pragmatic.physical_traversal=true")
    assert done.returncode == 0, done.stderr
    out = follower.parent.parent / "eval" / f"{follower.stem}_pragmatic_state_factored_beam3_weight0.95_physical"
    board = {e["instr_id"]: e["trajectory"] for e in json.loads((out / "trajectories_val_unseen.json").read_text())}
    metrics = json.loads((out / "metrics_val_unseen.json").read_text())
    prag = json.loads((out / "pragmatic_val_unseen.json").read_text())
    assert prag["summary"]["physical_traversal"] is True
    assert metrics["pl"] == pytest.approx(prag["summary"]["mean_traversal_length"])
    assert prag["summary"]["mean_traversal_length"] >= prag["summary"]["mean_route_length"]
    for iid, entry in prag["candidates"].items():  # the walk ends where the chosen route ends
        assert board[iid][-1][0] == entry["routes"][entry["chosen"]]["path"][-1]
        assert entry["expanded"] >= 1


def test_the_eval_command_refuses_bad_pragmatic_settings_in_one_line(synthetic_runs, tmp_path, capsys):
    from fgr2r.eval.__main__ import main
    from fgr2r.run.config import compose

    follower, speaker = synthetic_runs
    common = [f"ckpt={follower}", "split=val_unseen", f"out_dir={tmp_path / 'out'}"]
    # as a command once (the process's exit status and last line) ...
    done = _eval_command(*common, "pragmatic.beam=0", f"pragmatic.speaker={speaker}")
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith(
        "error: field 'pragmatic.beam': got 0; expected an integer >= 1"), done.stderr
    # ... and the other refusals through the same entry, in this process
    for overrides, message in [(["pragmatic.enabled=true"], "error: pragmatic.weight=0.95 needs pragmatic.speaker"),
                               ([f"pragmatic.speaker={tmp_path / 'nope.pt'}"],
                                f"error: {tmp_path / 'nope.pt'}: no such speaker checkpoint")]:
        with pytest.raises(SystemExit) as exit_:
            main.__wrapped__(compose([*common, *overrides, "progress=false", "device=cpu"], config_name="eval"))
        assert exit_.value.code == 2
        err = capsys.readouterr().err
        assert err.strip().splitlines()[-1].startswith(message), err
    assert not (tmp_path / "out").exists()
