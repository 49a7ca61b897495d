"""The paper's analyses of one evaluation (Hong et al. 2020, section 5.3).

- **Shift confusion** (Table 3): TP, TN, FP, FN of the predicted shift against the ground-truth
  shift over every step where a shift was possible, with accuracy, precision, recall, F1.
- **Traceability**: per sub-instruction, the sub-trajectory the agent walked while reading it,
  its nDTW against the human sub-path, and the distance (metres) from the sub-path's end to
  where the agent shifted away from it (or stopped).
- **Clustering** (Table 4): the split's sub-instructions grouped by complete-linkage
  agglomerative clustering on 1 - sentence-BLEU-4, clusters ranked by their mean distance.

All of it reads what an evaluation wrote (``RUN_DIR/eval/<name>/``): ``trajectories_<split>.json``
and ``steps_<split>.json`` (see :mod:`fgr2r.eval.evaluate`).

How a step record reads: at step ``t`` the agent stands at ``trajectory[t]`` (= the record's
``viewpoint``), reads sub-instruction ``pointer``, acts and arrives at ``trajectory[t + 1]``; the
shift decided there (``shift``) moves the pointer for step ``t + 1``. So the sub-trajectory of
sub-instruction k is ``trajectory[first : last + 2]`` with ``first`` / ``last`` the first and last
step whose pointer is k: consecutive sub-trajectories share their boundary viewpoint, exactly as
the human sub-paths do.
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
import re
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fgr2r import atomic
from fgr2r.data.episodes import Episode
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError, read_json
from fgr2r.eval.evaluate import ShiftStats
from fgr2r.eval.metrics import ndtw
from fgr2r.run.config import read_run_config
from fgr2r.run.logger import read_metrics

BLEU_EPSILON = 0.1  # nltk SmoothingFunction().method1's default epsilon
BLEU_ORDER = 4
_BLEU_CACHE_VERSION = 1


# ------------------------------------------------------------------------------ finding an evaluation
@dataclass
class Evaluation:
    """One evaluation of a run on one split, as written to disk."""

    run_dir: Path
    folder: Path  # RUN_DIR/eval/<name>
    split: str
    trajectories: dict[str, list[str]]  # instr_id -> viewpoint ids, start first
    steps: dict[str, list[dict]]  # instr_id -> per-step records
    summary: dict  # metrics_<split>.json ({} when absent)
    why: str  # how the folder was chosen, for the reader


def _iteration(folder: Path) -> int:
    m = re.fullmatch(r"iter(\d+)", folder.name)
    return int(m.group(1)) if m else -1


def recorded_best_iteration(run_dir: Path) -> int | None:
    """The iteration whose evaluation was best by the run's ``select.split`` / ``select.metric``
    (as the trainer selects: the first best), from ``metrics.jsonl``; None when unknown."""
    try:
        cfg = read_run_config(run_dir / "config.yaml", ("select.split", "select.metric"))
        key = f"{cfg.select.split}/{cfg.select.metric}"
        lower = cfg.select.metric in ("ne", "pl")
        rows = read_metrics(run_dir / "metrics.jsonl")
    except (OSError, ValueError, KeyError, AttributeError):  # no config, no history, no select: the latest
        return None
    rows = [r for r in rows if key in r]
    if not rows:
        return None
    best = rows[0]
    for r in rows[1:]:
        if (r[key] < best[key]) if lower else (r[key] > best[key]):
            best = r
    return int(best["iteration"])


def find_evaluation(run_dir: str | os.PathLike, split: str, eval_dir: str | None = None) -> tuple[Path, str]:
    """The folder of the evaluation to analyse and why it was chosen: ``eval_dir`` when named,
    else the best checkpoint's evaluation, else the latest one that has ``split``."""
    run = Path(run_dir)
    if not run.is_dir():
        raise DataError("no such run directory", file=str(run))
    root = run / "eval"
    need = f"steps_{split}.json"
    if eval_dir is not None:
        folder = root / eval_dir
        if not (folder / need).exists():
            raise DataError(f"no evaluation of {split} here (no {need})", file=str(folder))
        return folder, "named"
    have = sorted((p.parent for p in root.glob(f"*/{need}")), key=lambda p: (_iteration(p), p.stat().st_mtime))
    if not have:
        raise DataError(f"no evaluation of {split} here (no */{need}; run python -m fgr2r.eval)", file=str(root))
    best = recorded_best_iteration(run)
    if best is not None:
        folder = root / f"iter{best:06d}"
        if folder in have:
            return folder, f"best checkpoint (iteration {best})"
        return have[-1], f"latest (the best iteration {best} has no {need})"
    return have[-1], "latest"


def load_evaluation(run_dir: str | os.PathLike, split: str, eval_dir: str | None = None) -> Evaluation:
    from fgr2r.eval.score import read_trajectories

    folder, why = find_evaluation(run_dir, split, eval_dir)
    steps = read_json(folder / f"steps_{split}.json")
    if not isinstance(steps, dict):
        raise DataError("expected {instr_id: [step records]}", file=str(folder / f"steps_{split}.json"))
    traj_file = folder / f"trajectories_{split}.json"
    trajectories = read_trajectories(traj_file)
    metrics_file = folder / f"metrics_{split}.json"
    summary = read_json(metrics_file) if metrics_file.exists() else {}
    return Evaluation(Path(run_dir), folder, split, trajectories, steps, summary, why)


def load_split_episodes(split: str, root: str | os.PathLike, graph: NavGraph) -> list[Episode]:
    """The split's episodes, with sub-instructions and sub-paths when FGR2R has the split."""
    from fgr2r.data.episodes import load_fgr2r, load_r2r, split_file

    if split_file("fgr2r", split, root).exists():
        return load_fgr2r(split, root, graph)
    return load_r2r(split, root, graph)


# ------------------------------------------------------------------------------ shift confusion
def shift_confusion(steps: Mapping[str, Sequence[dict]]) -> dict[str, float]:
    """Table 3 from per-step records: TP, TN, FP, FN over the steps with ``shift_valid``
    (predicted ``shift`` vs ``shift_gt > 0``), accuracy, precision, recall, F1 and ``steps``."""
    predicted, truth = [], []
    for iid, records in steps.items():
        for rec in records:
            if "shift_valid" not in rec:
                raise DataError("no shift records (an agent without the sub-instruction module?)",
                                item=iid, field="shift_valid")
            if rec["shift_valid"]:
                predicted.append(bool(rec["shift"]))
                truth.append(int(rec["shift_gt"]) > 0)
    stats = ShiftStats()
    stats.add(np.asarray(predicted, dtype=bool), np.asarray(truth, dtype=bool))
    return {**stats.as_dict(), "steps": len(predicted)}


# ------------------------------------------------------------------------------ traceability
def pointer_spans(pointers: Sequence[int], count: int) -> list[tuple[int, int] | None]:
    """Per sub-instruction 0..count-1, the (first, last) step whose pointer is k; None when the
    agent never read it. Re-reading (the pointer coming back to k) extends k's span."""
    spans: list[tuple[int, int] | None] = [None] * count
    for t, k in enumerate(pointers):
        if not 0 <= k < count:
            raise ValueError(f"pointer {k} at step {t} is outside 0..{count - 1}")
        spans[k] = (t, t) if spans[k] is None else (spans[k][0], t)
    return spans


def sub_trajectories(trajectory: Sequence[str], pointers: Sequence[int], count: int) -> list[list[str] | None]:
    """The viewpoints walked while reading each sub-instruction: ``trajectory[first : last + 2]``
    (``trajectory`` has one viewpoint more than there are steps; see the module docstring)."""
    if len(trajectory) != len(pointers) + 1:
        raise ValueError(f"a trajectory of {len(trajectory)} viewpoints needs {len(trajectory) - 1} "
                         f"step records, got {len(pointers)}")
    return [None if s is None else list(trajectory[s[0]: s[1] + 2]) for s in pointer_spans(pointers, count)]


@dataclass
class SubTrace:
    """How the agent followed one sub-instruction. Distances in metres."""

    instr_id: str
    k: int  # position of the sub-instruction in its instruction
    text: str  # its words, space-joined
    sub_path: tuple[int, int]  # 0-based inclusive indices into the episode's path
    path_viewpoints: int  # viewpoints of the human sub-path
    reached: bool  # the agent read it at some step
    shifted: bool  # it left it by a predicted shift (else it stopped, or never read it)
    first_step: int | None = None
    last_step: int | None = None
    walked: list[str] = field(default_factory=list)  # the agent's sub-trajectory (viewpoint ids)
    ndtw: float = math.nan  # nDTW of ``walked`` against the human sub-path
    distance: float = math.nan  # sub-path end -> where the agent shifted away (or stopped)


def trace_episode(graph: NavGraph, episode: Episode, trajectory: Sequence[str], steps: Sequence[dict]) -> list[SubTrace]:
    """One :class:`SubTrace` per sub-instruction of an FGR2R episode."""
    if episode.sub_instructions is None or episode.sub_paths is None:
        return []
    count = len(episode.sub_instructions)
    pointers = [int(s["pointer"]) for s in steps]
    walks = sub_trajectories(trajectory, pointers, count)
    spans = pointer_spans(pointers, count)
    path = graph.indices(episode.scan, episode.path)
    out = []
    for k, ((s, e), words, walk, span) in enumerate(zip(episode.sub_paths, episode.sub_instructions, walks, spans)):
        row = SubTrace(episode.instr_id, k, " ".join(words), (s, e), e - s + 1, walk is not None, False)
        if walk is not None:
            idx = graph.indices(episode.scan, walk)
            row.first_step, row.last_step = span
            row.walked = walk
            row.shifted = bool(steps[span[1]].get("shift"))
            row.ndtw = ndtw(graph, idx, path[s:e + 1])
            row.distance = graph.distance(int(path[e]), int(idx[-1]))
        out.append(row)
    return out


def trace(graph: NavGraph, episodes: Iterable[Episode], trajectories: Mapping[str, Sequence[str]],
          steps: Mapping[str, Sequence[dict]]) -> list[SubTrace]:
    """Sub-instruction traces of every evaluated episode that has sub-instructions."""
    rows: list[SubTrace] = []
    for ep in episodes:
        if ep.instr_id not in trajectories or ep.sub_instructions is None:
            continue
        if ep.instr_id not in steps:
            raise DataError("no step records for an evaluated episode", item=ep.instr_id)
        try:
            rows.extend(trace_episode(graph, ep, trajectories[ep.instr_id], steps[ep.instr_id]))
        except (ValueError, KeyError) as exc:
            raise DataError(str(exc), item=ep.instr_id, field="steps") from None
    return rows


TRACE_COLUMNS = ("instr_id", "k", "text", "sub_path", "path_viewpoints", "reached", "shifted", "first_step",
                 "last_step", "walked_viewpoints", "ndtw", "distance")


def trace_table(rows: Sequence[SubTrace]) -> list[dict]:
    """Flat rows for CSV: the sub-path as ``start-end`` and the length of the walk."""
    return [{"instr_id": r.instr_id, "k": r.k, "text": r.text, "sub_path": f"{r.sub_path[0]}-{r.sub_path[1]}",
             "path_viewpoints": r.path_viewpoints, "reached": r.reached, "shifted": r.shifted,
             "first_step": r.first_step, "last_step": r.last_step, "walked_viewpoints": len(r.walked),
             "ndtw": r.ndtw, "distance": r.distance} for r in rows]


def trace_summary(rows: Sequence[SubTrace]) -> dict[str, float]:
    reached = [r for r in rows if r.reached]
    return {"sub_instructions": len(rows), "reached": len(reached),
            "shifted": sum(r.shifted for r in rows),
            "mean_ndtw": float(np.mean([r.ndtw for r in reached])) if reached else math.nan,
            "mean_distance": float(np.mean([r.distance for r in reached])) if reached else math.nan}


# ------------------------------------------------------------------------------ sentence BLEU
def _ngram_matrices(sentences: Sequence[Sequence[str]], order: int):
    """Per n = 1..order, the (N, V_n) sparse count matrix of the sentences' n-grams."""
    from scipy.sparse import csr_matrix

    mats = []
    for n in range(1, order + 1):
        vocab: dict[tuple, int] = {}
        rows, cols, vals = [], [], []
        for i, words in enumerate(sentences):
            counts = Counter(tuple(words[j:j + n]) for j in range(len(words) - n + 1))
            for g, c in counts.items():
                rows.append(i)
                cols.append(vocab.setdefault(g, len(vocab)))
                vals.append(c)
        mats.append(csr_matrix((np.asarray(vals, dtype=np.float32), (rows, cols)),
                               shape=(len(sentences), max(len(vocab), 1))))
    return mats


def _thresholds(counts) -> list:
    """[C >= t] for t = 1..max count, as float32 sparse matrices: sum_g min(C[i, g], C[j, g]) is
    the sum over t of ([C >= t] [C >= t]^T)[i, j] (counts are small integers)."""
    top = int(counts.max()) if counts.nnz else 0
    return [(counts >= t).astype(np.float32).tocsr() for t in range(1, top + 1)]


def _clipped_matches(levels: list, rows: slice, n: int) -> np.ndarray:
    """(R, N) float64 clipped n-gram matches between the sentences ``rows`` and every sentence."""
    out = np.zeros((rows.stop - rows.start, n))
    for b in levels:
        out += (b[rows] @ b.T).toarray()
    return out


def bleu_similarity(sentences: Sequence[Sequence[str]], epsilon: float = BLEU_EPSILON, block: int = 512,
                    progress: bool = False) -> np.ndarray:
    """Symmetrised sentence-BLEU-4 between every pair of (distinct) sentences, condensed
    (the order of ``scipy.spatial.distance.squareform``), float32 in [0, 1].

    Pair (i, j) is the mean of nltk's ``sentence_bleu([j], i)`` and ``sentence_bleu([i], j)``
    with uniform weights and ``SmoothingFunction(epsilon).method1`` (a zero n-gram match count
    becomes ``epsilon``, over the unnormalised count of hypothesis n-grams, as nltk does), and no
    unigram match gives 0. Computed in row blocks from sparse n-gram count matrices instead of
    N^2 calls; ``tests/test_analysis.py`` checks it against nltk.
    """
    n = len(sentences)
    lengths = np.array([len(s) for s in sentences], dtype=np.float64)  # (N,)
    if np.any(lengths == 0):
        raise ValueError("an empty sentence has no BLEU")
    levels = [_thresholds(c) for c in _ngram_matrices(sentences, BLEU_ORDER)]
    out = np.empty(n * (n - 1) // 2, dtype=np.float32)
    starts = range(0, n, block)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="sentence BLEU", unit="block")
    w = 1.0 / BLEU_ORDER
    for a in starts:
        rows = slice(a, min(a + block, n))
        li, lj = lengths[rows, None], lengths[None, :]  # (R, 1), (1, N)
        log_fwd = np.zeros((rows.stop - a, n))  # hypothesis i (this block), reference j
        log_bwd = np.zeros((rows.stop - a, n))  # hypothesis j, reference i
        for order, lv in enumerate(levels, start=1):
            m = _clipped_matches(lv, rows, n)  # (R, N), symmetric in (hypothesis, reference)
            if order == 1:
                matched = m > 0
            num = np.where(m > 0, m, epsilon)
            log_fwd += w * (np.log(num) - np.log(np.maximum(1.0, li - order + 1)))
            log_bwd += w * (np.log(num) - np.log(np.maximum(1.0, lj - order + 1)))
        bp_fwd = np.where(li > lj, 1.0, np.exp(1.0 - lj / li))
        bp_bwd = np.where(lj > li, 1.0, np.exp(1.0 - li / lj))
        sim = 0.5 * matched * (bp_fwd * np.exp(log_fwd) + bp_bwd * np.exp(log_bwd))  # (R, N)
        for r, i in enumerate(range(rows.start, rows.stop)):
            at = n * i - i * (i + 1) // 2
            out[at: at + n - i - 1] = sim[r, i + 1:]
    return out


def sentence_key(sentences: Sequence[Sequence[str]], epsilon: float = BLEU_EPSILON) -> str:
    """Content hash of the sentences and the BLEU settings (the cache key)."""
    h = hashlib.sha1(f"bleu{BLEU_ORDER}:eps{epsilon}:v{_BLEU_CACHE_VERSION}\n".encode())
    for s in sentences:
        h.update((" ".join(s) + "\n").encode())
    return h.hexdigest()[:16]


def cached_bleu_similarity(sentences: Sequence[Sequence[str]], cache_dir: str | os.PathLike | None,
                           progress: bool = False, log: Callable = print) -> np.ndarray:
    """:func:`bleu_similarity`, kept in ``cache_dir/bleu4_<content hash>.npy`` (None: no cache)."""
    if cache_dir is None:
        return bleu_similarity(sentences, progress=progress)
    path = Path(cache_dir) / f"bleu4_{sentence_key(sentences)}.npy"
    expected = len(sentences) * (len(sentences) - 1) // 2
    if path.exists():
        try:
            sim = np.load(path)
            if sim.shape == (expected,):
                log(f"BLEU matrix from the cache {path}")
                return sim
        except (OSError, ValueError):  # a half-written or foreign file: recompute it
            pass
    sim = bleu_similarity(sentences, progress=progress)
    with atomic.atomic_path(path) as tmp:
        np.save(tmp, sim)
    return sim


# ------------------------------------------------------------------------------ clustering
@dataclass
class Cluster:
    """One cluster of sub-instructions; means over its occurrences (those the agent read, for
    distance and nDTW)."""

    rank: int  # 1 = lowest mean distance
    cluster: int  # the label scipy's fcluster gave
    frequency: int  # occurrences of its sub-instructions in the split
    distinct: int  # distinct sub-instructions
    reached: int  # occurrences the agent read
    mean_distance: float  # metres
    mean_ndtw: float
    mean_viewpoints: float  # viewpoints of the human sub-paths
    representative: str  # the medoid: max count-weighted summed similarity within the cluster
    members: tuple[str, ...] = ()  # its distinct sub-instructions, sorted (in the JSON, not the CSV)


def cluster_labels(similarity: np.ndarray, n_clusters: int) -> np.ndarray:
    """Complete-linkage agglomerative clustering on the condensed distance ``1 - similarity``
    into at most ``n_clusters`` clusters; labels 1..n per item."""
    from scipy.cluster.hierarchy import fcluster, linkage

    m = round((1 + math.sqrt(1 + 8 * len(similarity))) / 2) if len(similarity) else 1
    if m == 1:
        return np.ones(1, dtype=np.int64)
    dist = 1.0 - similarity.astype(np.float64)
    np.clip(dist, 0.0, 1.0, out=dist)
    z = linkage(dist, method="complete")
    return fcluster(z, t=min(n_clusters, m), criterion="maxclust").astype(np.int64)


def _square_block(similarity: np.ndarray, n: int, members: np.ndarray) -> np.ndarray:
    """The (M, M) similarity of ``members`` from the condensed vector, 1 on the diagonal."""
    i, j = np.meshgrid(members, members, indexing="ij")
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    flat = n * lo - lo * (lo + 1) // 2 + (hi - lo - 1)
    out = similarity[np.where(lo == hi, 0, flat)].astype(np.float64)
    out[lo == hi] = 1.0
    return out


def cluster_sub_instructions(rows: Sequence[SubTrace], n_clusters: int = 100, cache_dir: str | os.PathLike | None = None,
                             progress: bool = False, log: Callable = print) -> list[Cluster]:
    """Table 4: the sub-instructions of ``rows`` in ``n_clusters`` clusters, ranked by mean
    distance (ascending; clusters the agent never reached last).

    Identical sub-instructions are one item with a count: they are at distance 0, which under
    complete linkage is the same as clustering every occurrence.
    """
    if not rows:
        raise ValueError("no sub-instructions to cluster")
    counts = Counter(r.text for r in rows)
    texts = sorted(counts)
    index = {t: u for u, t in enumerate(texts)}
    sentences = [t.split() for t in texts]
    weight = np.array([counts[t] for t in texts], dtype=np.float64)
    log(f"{len(rows)} sub-instructions, {len(texts)} distinct: {len(texts) * (len(texts) - 1) // 2} BLEU pairs")
    sim = cached_bleu_similarity(sentences, cache_dir, progress, log)
    labels = cluster_labels(sim, n_clusters)
    unit = np.array([index[r.text] for r in rows])
    label_of_row = labels[unit]
    dist = np.array([r.distance for r in rows])
    nd = np.array([r.ndtw for r in rows])
    vps = np.array([r.path_viewpoints for r in rows], dtype=np.float64)
    out = []
    for c in np.unique(labels):
        members = np.flatnonzero(labels == c)
        block = _square_block(sim, len(texts), members)
        medoid = members[int(np.argmax(block @ weight[members]))]
        mine = label_of_row == c
        reached = mine & ~np.isnan(dist)
        out.append(Cluster(0, int(c), int(mine.sum()), len(members), int(reached.sum()),
                           float(dist[reached].mean()) if reached.any() else math.nan,
                           float(nd[reached].mean()) if reached.any() else math.nan,
                           float(vps[mine].mean()), texts[medoid], tuple(texts[m] for m in members)))
    out.sort(key=lambda c: (math.isnan(c.mean_distance), c.mean_distance, -c.frequency))
    for r, c in enumerate(out, start=1):
        c.rank = r
    return out


# ------------------------------------------------------------------------------ writing
def write_json(path: Path, obj) -> Path:
    return atomic.write_json(path, obj, indent=1, default=_json_default, allow_nan=True)


def _json_default(obj):
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_csv(path: Path, rows: Sequence[Mapping], columns: Sequence[str]) -> Path:
    with atomic.atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns))
        w.writeheader()
        for row in rows:
            w.writerow({k: row[k] for k in columns})
    return path


def clusters_as_rows(clusters: Sequence[Cluster]) -> list[dict]:
    return [asdict(c) for c in clusters]


CLUSTER_COLUMNS = tuple(f for f in Cluster.__dataclass_fields__ if f != "members")
