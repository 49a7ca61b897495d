"""The batched simulators against straightforward per-agent implementations of the same rules."""

import math

import numpy as np
import pytest
from worlds import write_connectivity

from fgr2r.data.graph import NavGraph
from fgr2r.data.views import nearest_view
from fgr2r.eval.score import score
from fgr2r.sim.actions import StopLayout, angle_features, panorama_angles
from fgr2r.sim.lowlevel import DOWN, FORWARD, LEFT, RIGHT, STOP, UP, LowLevelEnv
from fgr2r.sim.panoramic import PanoramicEnv


def _traj_dict(episodes, env):
    return {e.instr_id: [s[0] for s in t] for e, t in zip(episodes, env.trajectories())}


# ------------------------------------------------------------------------------------ panoramic
def test_nearest_view_is_the_argmin_over_the_36_view_centres():
    rng = np.random.default_rng(0)
    h = rng.uniform(-7, 7, 2000)
    e = rng.uniform(-1.2, 1.2, 2000)
    centres_h = (np.arange(36) % 12) * np.pi / 6
    centres_e = (np.arange(36) // 12 - 1) * np.pi / 6
    dh = np.angle(np.exp(1j * (h[:, None] - centres_h[None])))
    brute = np.argmin(dh**2 + (e[:, None] - centres_e[None]) ** 2, axis=1)
    np.testing.assert_array_equal(nearest_view(h, e), brute)


def test_candidates_are_the_neighbours_with_their_directions(tmp_path):
    vps = write_connectivity(tmp_path, "s", [(0, 0, 0), (2, 0, 0), (0, -3, 0.5)], [(0, 1), (0, 2)])
    g = NavGraph.load(tmp_path, ["s"])
    env = PanoramicEnv(g)
    obs = env.reset_arrays([0], [1], [np.pi / 2])  # facing east, toward vp 1
    assert obs.candidate[0, :2].tolist() == [1, 2] and obs.candidate_mask[0].tolist() == [True, True]
    assert obs.candidate_heading[0, 0] == pytest.approx(0.0)  # straight ahead
    assert obs.candidate_heading[0, 1] == pytest.approx(np.pi / 2)  # south is to the right of east
    assert obs.candidate_elevation[0, 1] == pytest.approx(math.atan2(0.5, 3.0))
    assert obs.candidate_distance[0, 1] == pytest.approx(math.sqrt(9.25))
    assert obs.candidate_view[0].tolist() == [3 + 12, 6 + 12]
    assert obs.teacher[0] == 0 and obs.distance_to_goal[0] == pytest.approx(2.0)
    obs = env.step([1])  # move south: the agent now faces south
    assert obs.viewpoint[0] == 2 and obs.heading[0] == pytest.approx(np.pi)
    obs = env.step([-1])
    assert obs.ended[0]
    assert env.trajectories()[0] == [[vps[0], np.pi / 2, 0.0], [vps[2], pytest.approx(np.pi), 0.0],
                                     [vps[2], pytest.approx(np.pi), 0.0]]


def test_an_invalid_slot_is_refused(tmp_path):
    write_connectivity(tmp_path, "s", [(0, 0, 0), (2, 0, 0)], [(0, 1)])
    env = PanoramicEnv(NavGraph.load(tmp_path, ["s"]))
    env.reset_arrays([0], [1], [0.0])
    with pytest.raises(ValueError, match="slot 1 is not a candidate"):
        env.step([1])


@pytest.mark.realdata
def test_following_the_panoramic_teacher_walks_shortest_paths(real_graph, val_unseen):
    env = PanoramicEnv(real_graph)
    obs = env.reset(val_unseen)
    while not obs.ended.all():
        obs = env.step(obs.teacher)
    result = score(real_graph, val_unseen, _traj_dict(val_unseen, env))
    assert result.summary["sr"] == 1.0 and result.summary["spl"] == 1.0
    shortest = np.mean([real_graph.distance(real_graph.index(e.scan, e.start), real_graph.index(e.scan, e.goal))
                        for e in val_unseen])
    assert result.summary["pl"] == pytest.approx(shortest, rel=1e-12)


@pytest.mark.realdata
def test_panoramic_observation_equals_a_per_agent_build(real_graph, val_unseen):
    rng = np.random.default_rng(1)
    batch = val_unseen[:64]
    env = PanoramicEnv(real_graph)
    obs = env.reset(batch)
    goals = [real_graph.index(e.scan, e.goal) for e in batch]
    for _ in range(8):
        for b in range(len(batch)):
            cur = int(obs.viewpoint[b])
            nbrs = [int(n) for n in real_graph.neighbours[cur] if n >= 0]
            assert obs.candidate[b][obs.candidate_mask[b]].tolist() == nbrs
            for k, n in enumerate(nbrs):
                d = real_graph.positions[n] - real_graph.positions[cur]
                rel = math.atan2(d[0], d[1]) - obs.heading[b]
                diff = obs.candidate_heading[b, k] - rel
                assert math.sin(diff) == pytest.approx(0, abs=1e-9) and math.cos(diff) > 0
                assert -math.pi < obs.candidate_heading[b, k] <= math.pi
                assert obs.candidate_distance[b, k] == pytest.approx(float(np.linalg.norm(d)))
            if goals[b] == cur:
                assert obs.teacher[b] == -1
            else:
                assert nbrs[obs.teacher[b]] in real_graph.shortest_path(cur, goals[b])[1:2] or math.isclose(
                    real_graph.edge_length(cur, nbrs[obs.teacher[b]]) + real_graph.distance(nbrs[obs.teacher[b]], goals[b]),
                    real_graph.distance(cur, goals[b]))
            assert obs.distance_to_goal[b] == pytest.approx(real_graph.distance(cur, goals[b]))
        counts = obs.candidate_mask.sum(1)
        obs = env.step(rng.integers(0, counts))


def test_max_steps_ends_every_episode(tmp_path):
    write_connectivity(tmp_path, "s", [(0, 0, 0), (2, 0, 0)], [(0, 1)])
    env = PanoramicEnv(NavGraph.load(tmp_path, ["s"]), max_steps=3)
    obs = env.reset_arrays([0, 0], [1, 1], [0.0, 0.0])
    for _ in range(3):
        obs = env.step([0, 0])
    assert obs.ended.all() and len(env.trajectory_indices()[0]) == 4


def test_is_stop_names_the_actions_that_end_an_episode(tmp_path):
    write_connectivity(tmp_path, "s", [(0, 0, 0), (2, 0, 0)], [(0, 1)])
    graph = NavGraph.load(tmp_path, ["s"])
    panoramic = PanoramicEnv(graph)
    panoramic.reset_arrays([0, 0, 0], [1, 1, 1], [0.0, 0.0, 0.0])
    actions = np.array([-1, 0, -1])
    assert panoramic.is_stop(actions).tolist() == panoramic.step(actions).ended.tolist() == [True, False, True]
    low = LowLevelEnv(graph)
    low.reset_arrays([0, 0, 0], [1, 1, 1], [0.0, 0.0, 0.0])
    actions = np.array([STOP, FORWARD, LEFT])
    assert low.is_stop(actions).tolist() == low.step(actions).ended.tolist() == [True, False, False]


# ------------------------------------------------------------------------------------ STOP / angles
def test_stop_first_and_stop_last_map_the_teacher_and_back(tmp_path):
    write_connectivity(tmp_path, "s", [(0, 0, 0), (2, 0, 0), (0, 2, 0)], [(0, 1), (0, 2)])
    env = PanoramicEnv(NavGraph.load(tmp_path, ["s"]))
    obs = env.reset_arrays([0, 1], [2, 1], [0.0, 0.0])  # agent 1 is at its goal
    k = env.num_candidates
    for layout, expected in ((StopLayout("first"), [2, 0]), (StopLayout("last"), [1, k])):
        cands = layout.arrange(obs)
        assert cands.teacher.tolist() == expected
        assert cands.mask[:, cands.stop_index].all() and (cands.viewpoint[:, cands.stop_index] == -1).all()
        np.testing.assert_array_equal(layout.to_env(cands.teacher, k), obs.teacher)


def test_angle_feature_layouts():
    f = angle_features(np.array([0.5]), np.array([-0.25]), "blocks", repeat=3)[0]
    np.testing.assert_allclose(f, [math.sin(.5)] * 3 + [math.cos(.5)] * 3 + [math.sin(-.25)] * 3 + [math.cos(-.25)] * 3)
    f = angle_features(np.array([0.5]), np.array([-0.25]), "interleaved", repeat=2)[0]
    np.testing.assert_allclose(f, [math.sin(.5), math.cos(.5), math.sin(-.25), math.cos(-.25)] * 2)


def test_panorama_angles_are_relative_to_the_agent():
    h, e = panorama_angles(np.array([np.pi / 6]), np.array([0.0]))
    assert h[0, 1] == pytest.approx(0.0) and h[0, 0] == pytest.approx(2 * np.pi - np.pi / 6)
    assert e[0, 0] == pytest.approx(-np.pi / 6) and e[0, 30] == pytest.approx(np.pi / 6)


# ------------------------------------------------------------------------------------ low level
class ScalarMatterSim:
    """One agent, MatterSim's discretised semantics written plainly (evaluation.md)."""

    def __init__(self, graph, vp, heading, goal):
        self.g, self.vp, self.goal = graph, vp, goal
        self.k = round(heading / (math.pi / 6)) % 12
        self.level = 1
        self.ended = False

    def navigable(self):
        h = self.k * math.pi / 6
        e = (self.level - 1) * math.pi / 6
        cx, cy = math.sin(h), math.cos(h)
        locs = []
        for n in self.g.neighbours[self.vp]:
            if n < 0:
                continue
            tx, ty, tz = self.g.positions[n] - self.g.positions[self.vp]
            rh = math.atan2(tx * cy - ty * cx, tx * cx + ty * cy)
            if math.cos(rh) < math.cos(math.radians(40)):
                continue
            re = math.atan2(tz, math.hypot(tx, ty)) - e
            locs.append((math.sqrt(rh * rh + re * re), int(n), rh, re))
        locs.sort(key=lambda x: x[0])
        return [(n, rh, re) for _, n, rh, re in locs]

    def teacher(self):
        if self.vp == self.goal:
            return STOP
        nxt = int(self.g.next_hop(self.vp, self.goal))
        for n, rh, re in self.navigable():
            if n == nxt:
                if rh > math.pi / 6:
                    return RIGHT
                if rh < -math.pi / 6:
                    return LEFT
                if re > math.pi / 6 and self.level < 2:
                    return UP
                if re < -math.pi / 6 and self.level > 0:
                    return DOWN
                return FORWARD
        if self.level == 0:
            return UP
        if self.level == 2:
            return DOWN
        d = self.g.positions[nxt] - self.g.positions[self.vp]
        target = (math.pi / 2 - math.atan2(d[1], d[0])) % (2 * math.pi)
        h = self.k * math.pi / 6
        if (h > target and h - target < math.pi) or (target > h and target - h > math.pi):
            return LEFT
        return RIGHT

    def act(self, a):
        if self.ended:
            return
        if a == STOP:
            self.ended = True
        elif a == FORWARD:
            nav = self.navigable()
            if nav:
                self.vp = nav[0][0]
        elif a in (LEFT, RIGHT):
            self.k = (self.k + (1 if a == RIGHT else -1)) % 12
        elif a in (UP, DOWN):
            self.level = min(2, max(0, self.level + (1 if a == UP else -1)))


@pytest.mark.realdata
def test_low_level_env_equals_scalar_mattersim_semantics(real_graph, val_unseen):
    rng = np.random.default_rng(0)
    batch = val_unseen[::40][:48]
    env = LowLevelEnv(real_graph)
    obs = env.reset(batch)
    ref = [ScalarMatterSim(real_graph, int(obs.viewpoint[b]), e.heading, real_graph.index(e.scan, e.goal))
           for b, e in enumerate(batch)]
    for _ in range(150):
        for b, r in enumerate(ref):
            nav = r.navigable()
            assert obs.viewpoint[b] == r.vp and obs.view_index[b] == r.k + 12 * r.level
            assert obs.navigable[b][obs.navigable_mask[b]].tolist() == [n for n, _, _ in nav]
            np.testing.assert_allclose(obs.navigable_heading[b][obs.navigable_mask[b]], [x for _, x, _ in nav], atol=1e-12)
            assert obs.teacher[b] == (STOP if r.ended else r.teacher())
        actions = np.where(rng.random(len(ref)) < 0.5, obs.teacher, rng.integers(0, 5, len(ref)))
        for b, r in enumerate(ref):
            r.act(int(actions[b]))
        obs = env.step(actions)


@pytest.mark.realdata
def test_low_level_teacher_reaches_the_goal(real_graph, val_unseen):
    batch = val_unseen[:300]
    env = LowLevelEnv(real_graph, max_steps=60)
    obs = env.reset(batch)
    while not obs.ended.all():
        obs = env.step(obs.teacher)
    # R2R's teacher says "forward" when the next viewpoint is in view, but forward goes to the
    # nearest location in view (the official quirk), so a few episodes wander: still > 99%.
    assert score(real_graph, batch, _traj_dict(batch, env)).summary["sr"] > 0.99
