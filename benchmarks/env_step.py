"""Panoramic environment step with the full observation, batch 64, vs a per-agent Python build.

Workload: 64 start points = ``random.Random(0).sample`` of the 2349 R2R val_unseen instructions
(the workload MatterSim's own batch of 64 was timed on); each step every agent moves to a uniformly
random neighbour and the observation is built in full: candidate viewpoints, view indices,
relative headings, elevations, distances, masks, the teacher and the distance to the goal.

The baseline is the straightforward way: a Python loop over agents, candidate lists built from
adjacency lists and positions with ``math``, teacher and distance from dict-of-dicts shortest
paths (what R2RBatch keeps). Target: >= 25,000 batch-steps/s and >= 10x the baseline.

    python benchmarks/env_step.py [--steps 20000] [--data-dir DIR]
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from common import emit, real_data_root  # noqa: E402

from fgr2r.data.episodes import load_r2r  # noqa: E402
from fgr2r.data.graph import NavGraph  # noqa: E402
from fgr2r.sim.panoramic import PanoramicEnv  # noqa: E402


def vectorised(graph, batch, steps, seed=0):
    env = PanoramicEnv(graph)
    rng = np.random.default_rng(seed)
    obs = env.reset(batch)
    t = time.perf_counter()
    for _ in range(steps):
        counts = obs.candidate_mask.sum(1)
        obs = env.step((rng.random(len(counts)) * counts).astype(np.int64))
    return steps / (time.perf_counter() - t)


def per_agent(graph, batch, steps, seed=0):
    """The same observation built one agent at a time with Python containers."""
    import networkx as nx

    scans = sorted({e.scan for e in batch})
    adj, pos, dist, paths = {}, {}, {}, {}
    for s in scans:
        g = graph.to_networkx(s)
        dist[s] = dict(nx.all_pairs_dijkstra_path_length(g))
        paths[s] = dict(nx.all_pairs_dijkstra_path(g))
        for vp in g.nodes:
            adj[(s, vp)] = sorted(g.adj[vp])
            pos[(s, vp)] = tuple(g.nodes[vp]["position"])
    rng = random.Random(seed)
    state = [[e.scan, e.start, e.heading, e.goal] for e in batch]
    t = time.perf_counter()
    for _ in range(steps):
        observations = []
        for scan, vp, heading, goal in state:
            x0, y0, z0 = pos[(scan, vp)]
            cands = []
            for n in adj[(scan, vp)]:
                x, y, z = pos[(scan, n)]
                dx, dy, dz = x - x0, y - y0, z - z0
                h = math.atan2(dx, dy) % (2 * math.pi)
                e = math.atan2(dz, math.hypot(dx, dy))
                rel = (h - heading + math.pi) % (2 * math.pi) - math.pi
                view = int(round(h / (math.pi / 6))) % 12 + 12 * min(2, max(0, int(round(e / (math.pi / 6))) + 1))
                cands.append({"viewpoint": n, "view": view, "heading": rel, "elevation": e, "abs_heading": h,
                              "distance": math.sqrt(dx * dx + dy * dy + dz * dz)})
            path = paths[scan][vp][goal]
            teacher = -1 if len(path) == 1 else [c["viewpoint"] for c in cands].index(path[1])
            observations.append({"candidates": cands, "teacher": teacher, "distance": dist[scan][vp][goal]})
        for agent, ob in zip(state, observations):
            c = ob["candidates"][int(rng.random() * len(ob["candidates"]))]
            agent[1], agent[2] = c["viewpoint"], c["abs_heading"]
    return steps / (time.perf_counter() - t)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--baseline-steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--data-dir", default=None)
    args = parser.parse_args()
    root = real_data_root(args.data_dir)
    graph = NavGraph.load(root)
    episodes = load_r2r("val_unseen", root, graph)
    batch = random.Random(0).sample(episodes, 64)
    fast = max(vectorised(graph, batch, args.steps, seed=r) for r in range(args.repeats))
    slow = max(per_agent(graph, batch, args.baseline_steps, seed=r) for r in range(args.repeats))
    print(f"vectorised: {fast:,.0f} batch-steps/s   per-agent Python: {slow:,.0f} batch-steps/s   "
          f"ratio {fast / slow:.1f}x   (batch 64, best of {args.repeats})")
    emit({"batch": 64, "batch_steps_per_s": round(fast), "per_agent_python_batch_steps_per_s": round(slow),
          "ratio": round(fast / slow, 2), "target_batch_steps_per_s": 25000, "target_ratio": 10})


if __name__ == "__main__":
    main()
