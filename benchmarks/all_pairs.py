"""All-pairs shortest paths for the 90 Matterport3D scans: time and memory.

Measures, each in a fresh subprocess so peak RSS is its own: (a) loading the 90 graphs and
computing distances + next hops as arrays (no cache); (b) the same load served from the disk
cache; (c) the networkx dict-of-dicts distances of the official code, for comparison.

    python benchmarks/all_pairs.py [--data-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import emit, real_data_root  # noqa: E402

CHILD = r"""
import json, os, resource, sys, time
mode, root = sys.argv[1], sys.argv[2]
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
import numpy as np, networkx as nx
from fgr2r.data.graph import NavGraph
rss_imports = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
if mode == "networkx":
    g = NavGraph.load(root, cache=True)  # parse once; time only the dict APSP below
    t = time.perf_counter()
    rss_imports = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    d = {s: dict(nx.all_pairs_dijkstra_path_length(g.to_networkx(s))) for s in g.scans}
    nbytes = 0
else:
    g = NavGraph.load(root, cache=(mode == "cached"))
    nbytes = g.dist_flat.nbytes + g.next_slot_flat.nbytes
elapsed = time.perf_counter() - t
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"s": elapsed, "peak_rss_mb": rss / 1024, "rss_growth_mb": (rss - rss_imports) / 1024,
                  "array_mb": nbytes / 2**20}))
"""


def run(mode: str, root: Path, cache: str) -> dict:
    env = dict(__import__("os").environ, FGR2R_CACHE=cache)
    out = subprocess.run([sys.executable, "-c", CHILD, mode, str(root)], capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data-dir", default=None)
    args = parser.parse_args()
    root = real_data_root(args.data_dir)
    with tempfile.TemporaryDirectory() as cache:
        fresh = run("fresh", root, cache)
        run("cached", root, cache)  # writes the cache
        cached = run("cached", root, cache)
        baseline = run("networkx", root, cache)
    print(f"load 90 graphs + all-pairs arrays: {fresh['s']:.2f} s, arrays {fresh['array_mb']:.1f} MB, "
          f"peak RSS {fresh['peak_rss_mb']:.0f} MB")
    print(f"same, from the disk cache:         {cached['s']:.2f} s")
    print(f"networkx dict APSP distances only: {baseline['s']:.2f} s, RSS +{baseline['rss_growth_mb']:.0f} MB")
    emit({"scans": 90, "load_and_apsp_s": round(fresh["s"], 3), "cached_load_s": round(cached["s"], 3),
          "apsp_arrays_mb": round(fresh["array_mb"], 1), "peak_rss_mb": round(fresh["peak_rss_mb"], 1),
          "networkx_apsp_s": round(baseline["s"], 3), "networkx_rss_growth_mb": round(baseline["rss_growth_mb"], 1)})


if __name__ == "__main__":
    main()
