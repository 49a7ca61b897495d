"""Benchmark: memmap feature store vs parsing the official TSV, to the first training batch.

Writes once (cached under ``--work-dir``) a store of ``--viewpoints`` x 36 x ``--dim`` float32
random features (full size 10,567 x 36 x 2048: 3.1 GB = 2.9 GiB) and the same data as a TSV in
the official format (4.2 GB). Then, each in its own subprocess so that peak RSS
(``getrusage(RUSAGE_SELF).ru_maxrss``) is that run's alone, it times:

- memmap: open the store + gather the first batch (``--batch`` random viewpoints x 36 views);
  once with the store's pages evicted from the page cache (``posix_fadvise(DONTNEED)`` on that
  file only, no global cache drop) and once warm;
- tsv: parse the whole TSV into memory (``load_tsv``, with its pages evicted) + the same batch.

Both runs gather the same viewpoints and must agree on the batch checksum. Prints a table and,
as the last line, one JSON object with the figures.

Linux keeps ``ru_maxrss`` across ``execve``, so a child inherits its parent's high-water mark:
the parent therefore stays small (the data are written by a subprocess too), and each child also
reports ``VmHWM`` from ``/proc/self/status``, the peak of its own address space only.

    python benchmarks/feature_store.py                      # full size
    python benchmarks/feature_store.py --viewpoints 500     # quick
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FULL_VIEWPOINTS = 10_567
NUM_VIEWS = 36


def synthetic_keys(n: int, seed: int) -> list[tuple[str, str]]:
    """(scan, viewpoint) ids shaped like Matterport's: 90 scans of 11 chars, 32-hex viewpoints."""
    rng = np.random.default_rng(seed)
    alphabet = np.array(list("0123456789abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"))
    scans = ["".join(rng.choice(alphabet, 11)) for _ in range(90)]
    return [(scans[i * 90 // n], rng.bytes(16).hex()) for i in range(n)]


def random_rows(n: int, dim: int, seed: int, chunk: int = 128) -> Iterator[np.ndarray]:
    """n standard-normal (36, dim) float32 arrays, drawn a chunk at a time (bounded memory)."""
    rng = np.random.default_rng(seed + 1)
    for start in range(0, n, chunk):
        yield from rng.standard_normal((min(chunk, n - start), NUM_VIEWS, dim), dtype=np.float32)


def expected_bytes(n: int, dim: int) -> tuple[int, int]:
    """(store bytes, approximate TSV bytes) for n viewpoints."""
    raw = n * NUM_VIEWS * dim * 4
    return raw, raw * 4 // 3 + n * 70


def ensure_data(work_dir: Path, n: int, dim: int, seed: int) -> tuple[Path, Path]:
    """The cached store directory and TSV for (n, dim, seed), written if absent."""
    from fgr2r.atomic import atomic_path
    from fgr2r.data.features import DataError, MemmapFeatureStore, viewpoint_key, write_memmap_store

    work_dir.mkdir(parents=True, exist_ok=True)
    store_dir = work_dir / f"store_{n}x{dim}_seed{seed}"
    tsv = work_dir / f"features_{n}x{dim}_seed{seed}.tsv"
    store_bytes, tsv_bytes = expected_bytes(n, dim)
    need = (0 if store_dir.exists() else store_bytes) + (0 if tsv.exists() else tsv_bytes)
    free = shutil.disk_usage(work_dir).free
    if need and free < need + 2 * 1024**3:  # keep 2 GB spare for everyone else on the disk
        sys.exit(f"error: {work_dir}: needs {need / 1024**3:.1f} GiB (+2 GiB spare), "
                 f"{free / 1024**3:.1f} GiB free; try a smaller --viewpoints")
    ids = synthetic_keys(n, seed)
    if store_dir.exists():
        try:
            MemmapFeatureStore(store_dir)
        except DataError:
            shutil.rmtree(store_dir)
    if not store_dir.exists():
        print(f"writing store {store_dir} ({store_bytes / 1024**3:.2f} GiB) ...", flush=True)
        t0 = time.perf_counter()
        write_memmap_store(store_dir, [viewpoint_key(s, v) for s, v in ids],
                           random_rows(n, dim, seed), dim, source="benchmarks/feature_store.py")
        print(f"  {time.perf_counter() - t0:.1f} s", flush=True)
    if not tsv.exists():
        print(f"writing TSV {tsv} (~{tsv_bytes / 1024**3:.2f} GiB) ...", flush=True)
        t0 = time.perf_counter()
        store = MemmapFeatureStore(store_dir)
        with atomic_path(tsv) as partial, open(partial, "wb") as fh:  # renamed when complete: existence = valid
            for (scan, vp), row in zip(ids, store.array):
                # The official writer is csv.DictWriter(delimiter='\t'): no quoting, CRLF.
                fh.write(b"\t".join([scan.encode(), vp.encode(), b"640", b"480", b"60",
                                     base64.b64encode(np.ascontiguousarray(row).tobytes())]))
                fh.write(b"\r\n")
            fh.flush()
            os.fsync(fh.fileno())
        print(f"  {time.perf_counter() - t0:.1f} s", flush=True)
    return store_dir, tsv


def evict(path: Path) -> None:
    """Drop this file's clean pages from the page cache (only this file; no global drop)."""
    files = [path / "features.npy", path / "keys.json"] if path.is_dir() else [path]
    for file in files:
        fd = os.open(file, os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


def proc_status_mb(field: str) -> float:
    """A kB field of ``/proc/self/status`` in MB, nan if unavailable. ``VmHWM``: peak RSS of
    this process's own address space; ``RssAnon``/``RssFile``: private memory vs mapped page
    cache (which the kernel can drop and other processes share)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def child(kind: str, path: str, batch: int, seed: int) -> None:
    """One measurement, in its own process; prints one JSON line."""
    from fgr2r.data.features import MemmapFeatureStore, load_tsv

    rss_before_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    t0 = time.perf_counter()
    store = MemmapFeatureStore(path) if kind == "memmap" else load_tsv(path)
    t_open = time.perf_counter()
    rng = np.random.default_rng(seed)
    rows = rng.choice(len(store), size=min(batch, len(store)), replace=False)
    first = store.gather([store.keys[i] for i in rows])  # (batch, 36, D)
    t_batch = time.perf_counter()
    print(json.dumps({
        "open_s": t_open - t0,
        "open_first_batch_s": t_batch - t0,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "vm_hwm_mb": proc_status_mb("VmHWM"),
        "rss_anon_mb": proc_status_mb("RssAnon"),
        "rss_file_mb": proc_status_mb("RssFile"),
        "rss_after_imports_mb": rss_before_mb,
        "batch_shape": list(first.shape),
        "checksum": float(first.astype(np.float64).sum()),
    }))


def _child_cmd(args: argparse.Namespace, *extra: str) -> tuple[list[str], dict]:
    cmd = [sys.executable, __file__, "--batch", str(args.batch), "--seed", str(args.seed),
           "--viewpoints", str(args.viewpoints), "--dim", str(args.dim),
           "--work-dir", str(args.work_dir), *extra]
    path = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    return cmd, dict(os.environ, PYTHONPATH=path)


def run_child(kind: str, path: Path, args: argparse.Namespace) -> dict:
    cmd, env = _child_cmd(args, "--child", kind, "--path", str(path))
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work-dir", type=Path, default=Path("/tmp/fgr2r_bench_features"),
                        help="where the store and TSV are cached")
    parser.add_argument("--viewpoints", type=int, default=FULL_VIEWPOINTS)
    parser.add_argument("--dim", type=int, default=2048)
    parser.add_argument("--batch", type=int, default=64, help="viewpoints in the first batch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warm", action="store_true",
                        help="do not evict the files from the page cache before the runs")
    parser.add_argument("--child", choices=["memmap", "tsv", "prepare"], help=argparse.SUPPRESS)
    parser.add_argument("--path", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child == "prepare":
        ensure_data(args.work_dir, args.viewpoints, args.dim, args.seed)
        return 0
    if args.child:
        child(args.child, args.path, args.batch, args.seed)
        return 0

    cmd, env = _child_cmd(args, "--child", "prepare")
    if subprocess.run(cmd, env=env).returncode:
        return 1
    store_dir = args.work_dir / f"store_{args.viewpoints}x{args.dim}_seed{args.seed}"
    tsv = args.work_dir / f"features_{args.viewpoints}x{args.dim}_seed{args.seed}.tsv"
    cold = not args.warm
    if cold:
        evict(store_dir)
    memmap = run_child("memmap", store_dir, args)
    memmap_warm = run_child("memmap", store_dir, args)
    if cold:
        evict(tsv)
    print("parsing the TSV ...", flush=True)
    parsed = run_child("tsv", tsv, args)
    if memmap["checksum"] != parsed["checksum"]:
        print("error: the memmap and TSV batches differ", file=sys.stderr)
        return 1

    store_bytes = (store_dir / "features.npy").stat().st_size
    tsv_bytes = tsv.stat().st_size
    cache = "cold" if cold else "warm"
    print(f"\n{args.viewpoints} viewpoints x 36 x {args.dim} float32; first batch = "
          f"{args.batch} viewpoints; store {store_bytes / 1024**3:.2f} GiB, "
          f"TSV {tsv_bytes / 1024**3:.2f} GiB")
    print(f"{'run':<28}{'to first batch (s)':>20}{'peak RSS (MB)':>15}{'VmHWM':>7}"
          f"{'anon':>7}{'file':>7}")
    for label, r in ((f"memmap store, {cache}", memmap), ("memmap store, warm", memmap_warm),
                     (f"TSV parse (load_tsv), {cache}", parsed)):
        print(f"{label:<28}{r['open_first_batch_s']:>20.3f}{r['peak_rss_mb']:>15.0f}"
              f"{r['vm_hwm_mb']:>7.0f}{r['rss_anon_mb']:>7.0f}{r['rss_file_mb']:>7.0f}")
    print("(peak RSS = ru_maxrss, VmHWM = own address space; anon/file = private memory and "
          "mapped page cache at the end of the run, MB)")
    print(f"(RSS after imports, before any work: {memmap['rss_after_imports_mb']:.0f} MB)")
    print(json.dumps({
        "viewpoints": args.viewpoints,
        "dim": args.dim,
        "batch": args.batch,
        "page_cache": cache,
        "store_gib": round(store_bytes / 1024**3, 3),
        "tsv_gib": round(tsv_bytes / 1024**3, 3),
        "memmap_open_first_batch_s": round(memmap["open_first_batch_s"], 4),
        "memmap_open_s": round(memmap["open_s"], 4),
        "memmap_peak_rss_mb": round(memmap["peak_rss_mb"], 1),
        "memmap_vm_hwm_mb": round(memmap["vm_hwm_mb"], 1),
        "memmap_rss_anon_mb": round(memmap["rss_anon_mb"], 1),
        "memmap_rss_file_mb": round(memmap["rss_file_mb"], 1),
        "memmap_warm_open_first_batch_s": round(memmap_warm["open_first_batch_s"], 4),
        "memmap_warm_peak_rss_mb": round(memmap_warm["peak_rss_mb"], 1),
        "tsv_parse_s": round(parsed["open_s"], 2),
        "tsv_parse_first_batch_s": round(parsed["open_first_batch_s"], 2),
        "tsv_peak_rss_mb": round(parsed["peak_rss_mb"], 1),
        "tsv_vm_hwm_mb": round(parsed["vm_hwm_mb"], 1),
        "tsv_rss_anon_mb": round(parsed["rss_anon_mb"], 1),
        "rss_after_imports_mb": round(memmap["rss_after_imports_mb"], 1),
        "speedup": round(parsed["open_first_batch_s"] / memmap["open_first_batch_s"], 1),
        "batches_match": True,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
