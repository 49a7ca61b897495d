"""Collect evaluated runs into the with/without table beside the paper's numbers.

A run directory (written by training) holds ``config.yaml``, ``metrics.jsonl`` and
``eval/iterNNNNNN/metrics_<split>.json``. Each run contributes the evaluation at the iteration
its selection metric was best (``select.split`` / ``select.metric`` of its config), as the
official codes report; runs are grouped by (dataset, FGR4R rule, agent, subinstr, features) and
averaged over seeds; runs whose overrides set something else (``subinstr_module.span=adjacent``,
``agent.params.progress_monitor=false``) are rows of their own, named in a settings column, never
averaged as if they were seeds; a table with R4R runs names the dataset and rule of each row, adds
SDTW and CLS and sets the paper's R4R values (its appendix) beside them.
``max_iteration`` compares runs at an equal training budget: evaluations after it are ignored, so
a run trained longer contributes its best evaluation up to that iteration.
"""

from __future__ import annotations

import functools
import hashlib
import math
import re
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from fgr2r.atomic import atomic_path
from fgr2r.errors import DataError, os_error, read_json
from fgr2r.run.config import compose, read_run_config
from fgr2r.run.logger import read_metrics

# Hong et al. 2020, Table 1, R2R val unseen SR (%), ResNet-152 features: (without, with) the module.
PAPER_SR = {"seq2seq": (21.8, 22.9), "speaker_follower": (29.8, 34.7), "selfmonitor": (40.7, 42.4),
            "envdrop": (46.6, 46.7)}
# Its appendix, R4R val unseen SR (%) and nDTW (%): (without, with) the module.
PAPER_R4R = {"selfmonitor": ((25.8, 27.4), (41.0, 42.0)), "envdrop": ((31.2, 21.5), (39.0, 48.0))}
COLUMNS = ("pl", "ne", "osr", "sr", "spl", "ndtw")
R4R_COLUMNS = ("sdtw", "cls")  # path fidelity: R4R is judged by it, not by the goal alone
# Overrides that make no other experiment: the seed (averaged over), where and how the run ran,
# its budget (``max_iteration`` compares runs at one), and what the table's columns already show.
NOT_SETTINGS = frozenset({"seed", "run_dir", "data.root", "threads", "progress", "resume", "tensorboard", "device",
                          "iterations", "eval_every", "checkpoint_every", "log_every", "dataset.final_full_eval",
                          "agent", "subinstr", "features", "features.kind", "dataset", "dataset.name", "dataset.rule"})
_ABSENT = object()
# what a reader of finished runs takes from config.yaml, and the type each must have
RUN_KEYS = {"agent.name": str, "subinstr": bool, "features.kind": str, "seed": int}
SELECT_KEYS = {"select.split": str, "select.metric": str}


def checked_settings(cfg, path: Path, keys: dict[str, type]) -> None:
    """Each of ``keys`` in a run's config has its type (an integer seed, not ``1.5`` or ``"one"``;
    a boolean ``subinstr``): else one :class:`DataError` naming the file and the key."""
    for key, kind in keys.items():
        value = OmegaConf.select(cfg, key)
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            name = {str: "a string", bool: "true or false", int: "an integer"}[kind]
            raise DataError(f"{value!r} is not {name}", file=str(path), field=key)


def finite_number(value, file: Path | str, field: str) -> float:
    """``value`` as a float, when it is a finite number (not a string, a boolean, NaN or inf);
    else one :class:`DataError` naming the file and the field."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DataError(f"{value!r} is not a number", file=str(file), field=field)
    if not math.isfinite(value):
        raise DataError(f"{value!r} is not a finite number", file=str(file), field=field)
    return float(value)


def logged_values(history: list[dict], key: str, file: Path) -> list[dict]:
    """The rows of a run's ``metrics.jsonl`` that logged ``key`` with a finite value. A value that
    is not a number is refused (naming the file, the iteration and the key); a NaN or infinite one
    (a diverged evaluation) takes no part in a selection, as in training's own, where NaN is never
    better than anything."""
    rows = []
    for r in history:
        if key not in r:
            continue
        value = r[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise DataError(f"{value!r} is not a number", file=str(file), item=f"iteration {r['iteration']}",
                            field=key)
        if math.isfinite(value):
            rows.append(r)
    return rows


def read_metrics_file(path: Path, columns: Sequence[str] = ()) -> dict:
    """An evaluation's ``metrics_<split>.json``: a JSON object whose ``columns`` present are finite
    numbers; else one :class:`DataError` naming the file and the field."""
    metrics = read_json(path)
    if not isinstance(metrics, dict):
        raise DataError(f"expected a JSON object of metrics, found a {type(metrics).__name__}", file=str(path))
    for c in columns:
        if c in metrics:
            finite_number(metrics[c], path, c)
    return metrics


def run_identity(run: Path) -> tuple[str, str | None]:
    """What makes two run folders one run: the resolved path, and the run's own record of itself
    (the ``run_dir`` its config.yaml recorded when it ran, with the seed; else the content of its
    metrics.jsonl), which a copy of the folder (kept records, a copied run) shares."""
    cfg = read_run_config(run / "config.yaml")
    recorded = OmegaConf.select(cfg, "run_dir", default=None)
    if isinstance(recorded, str) and recorded:
        return str(run.resolve()), f"run_dir {recorded}, seed {OmegaConf.select(cfg, 'seed', default=None)}"
    digest = hashlib.sha256((run / "metrics.jsonl").read_bytes()).hexdigest()[:12]
    return str(run.resolve()), f"metrics.jsonl sha256 {digest}"


def distinct_runs(runs: Sequence[str | Path]) -> list[Path]:
    """The run folders, refusing one given twice: by its resolved path (the same folder, or one
    through a symlink) or by its record of itself (:func:`run_identity`; a copy of a run), which
    would otherwise be averaged as two seeds."""
    seen_paths: dict[str, Path] = {}
    seen_ids: dict[str, Path] = {}
    out = []
    for run in map(Path, runs):
        if not (run / "config.yaml").is_file() or not (run / "metrics.jsonl").is_file():
            out.append(run)  # not a run: best_evaluation names the missing file
            continue
        path, record = run_identity(run)
        if path in seen_paths:
            raise DataError(f"the same run as {seen_paths[path]} (one folder, given twice or through a symlink): "
                            "each run counts once", file=str(run))
        if record is not None and record in seen_ids:
            raise DataError(f"the same run as {seen_ids[record]} (both record {record}: a copy of it): "
                            "each run counts once", file=str(run))
        seen_paths[path] = run
        if record is not None:
            seen_ids[record] = run
        out.append(run)
    return out


def overridden_keys(run: Path) -> list[str]:
    """The dotted keys a run's command line set (``run.json``'s overrides, else Hydra's
    ``.hydra/overrides.yaml``; none when neither is kept), less :data:`NOT_SETTINGS`."""
    overrides, source = [], run / "run.json"
    if source.is_file():
        info = read_json(source)
        overrides = (info.get("overrides") if isinstance(info, dict) else None) or []
    elif (run / ".hydra" / "overrides.yaml").is_file():
        source = run / ".hydra" / "overrides.yaml"
        overrides = OmegaConf.to_container(OmegaConf.load(source)) or []
    if not isinstance(overrides, list):
        raise DataError("expected the overrides as a list of key=value strings", file=str(source), field="overrides")
    keys = {str(o).split("=", 1)[0].lstrip("+~") for o in overrides}
    return sorted(keys - NOT_SETTINGS)


def best_evaluation(run: Path, max_iteration: int | None = None, evaluation: str | None = None,
                    module_evaluation: str | None = None) -> dict:
    """The run's config and its metrics per split at the best iteration (≤ ``max_iteration``);
    with ``evaluation``, those of the run's one evaluation folder ``eval/*_<evaluation>`` instead
    (a checkpoint evaluated with other settings, e.g. ``min_steps-2``, ``oracle_shift``); with
    ``module_evaluation``, that folder for a run with the module only (``threshold-sr-val_seen``:
    the module's runs at the shift threshold chosen on val_seen, the baselines as trained)."""
    for name in ("config.yaml", "metrics.jsonl"):
        if not (run / name).is_file():
            raise DataError("not a training run directory (missing file)", file=str(run / name))
    cfg = read_run_config(run / "config.yaml", (*SELECT_KEYS, *RUN_KEYS))
    checked_settings(cfg, run / "config.yaml", {**SELECT_KEYS, **RUN_KEYS})
    key = f"{cfg.select.split}/{cfg.select.metric}"
    history = read_metrics(run / "metrics.jsonl")
    rows = logged_values(history, key, run / "metrics.jsonl")
    if max_iteration is not None:
        rows = [r for r in rows if r["iteration"] <= max_iteration]
    if not rows:
        bound = f" at or before iteration {max_iteration}" if max_iteration is not None else ""
        raise DataError(f"no evaluation logged for {key}{bound} (with a finite value)", file=str(run / "metrics.jsonl"),
                        field=key)
    lower = cfg.select.metric in ("ne", "pl")
    best = (min if lower else max)(rows, key=lambda r: r[key])
    last = max(r["iteration"] for r in rows)
    folder, iteration = run / "eval" / f"iter{best['iteration']:06d}", best["iteration"]
    if module_evaluation is not None and cfg.subinstr:
        evaluation = module_evaluation
    if evaluation is not None:
        found = sorted(p for p in (run / "eval").glob(f"*_{evaluation}") if p.is_dir())
        if len(found) != 1:
            raise DataError(f"expected one evaluation folder eval/*_{evaluation} (python -m fgr2r.eval ckpt=... "
                            f"writes it), found {len(found)}", file=str(run / "eval"))
        folder, iteration = found[0], evaluated_iteration(found[0], history, key, lower)
        if max_iteration is not None and iteration is not None and iteration > max_iteration:
            raise DataError(f"the evaluation {folder.name} is of the checkpoint at iteration {iteration}, after "
                            f"--max-iteration {max_iteration}: not a run at that budget", file=str(folder))
    splits = {p.stem[len("metrics_"):]: read_metrics_file(p, COLUMNS + R4R_COLUMNS)
              for p in sorted(folder.glob("metrics_*.json"))}
    dataset = str(OmegaConf.select(cfg, "dataset.name", default="r2r"))  # runs before R4R training: R2R
    rule = str(OmegaConf.select(cfg, "dataset.rule", default="–")) if dataset == "r4r" and cfg.subinstr else "–"
    return {"dataset": dataset, "rule": rule, "config": cfg, "overridden": overridden_keys(run),
            "agent": cfg.agent.name, "subinstr": bool(cfg.subinstr), "features": cfg.features.kind,
            "seed": int(cfg.seed), "iteration": iteration, "last_evaluated": last, "evaluation": folder.name,
            "splits": splits}


def evaluated_iteration(folder: Path, history: list[dict], key: str, lower: bool) -> int | None:
    """The training iteration of the checkpoint an evaluation folder evaluated: its
    ``checkpoint.json``, else read from the folder's name (``iterNNNNNN``; ``best_*``: the best
    evaluation by ``key`` in the run's whole ``history``, its metrics.jsonl rows; ``last``: the last
    logged iteration); None when neither says."""
    if (folder / "checkpoint.json").is_file():
        record = read_json(folder / "checkpoint.json")
        if not isinstance(record, dict):
            raise DataError(f"expected a JSON object with the checkpoint's iteration, found a {type(record).__name__}",
                            file=str(folder / "checkpoint.json"), field="iteration")
        iteration = record.get("iteration")
        if isinstance(iteration, int) and not isinstance(iteration, bool):
            return iteration
        if iteration is not None:  # null: a checkpoint that did not record it, read from the name below
            raise DataError(f"{iteration!r} is not an integer", file=str(folder / "checkpoint.json"), field="iteration")
    name = folder.name
    if re.match(r"iter\d{6}(_|$)", name):
        return int(name[4:10])
    if name.startswith("best_"):
        evaluated = logged_values(history, key, folder.parent.parent / "metrics.jsonl")
        return (min if lower else max)(evaluated, key=lambda r: r[key])["iteration"] if evaluated else None
    if name == "last" or name.startswith("last_"):
        return max((r["iteration"] for r in history if "iteration" in r), default=None)
    return None


@functools.cache
def default_config(agent: str, dataset: str):
    """Today's composed defaults for an agent and dataset (Hydra, no data read)."""
    return compose([f"agent={agent}", f"dataset={dataset}"])


def natural(key: tuple) -> tuple:
    """A row key for sorting, numbers in its text as numbers (``iterations=300`` before ``=1000``)."""
    return tuple(natural(k) if isinstance(k, tuple) else
                 tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", k))
                 if isinstance(k, str) else (k,) for k in key)


def setting_value(r: dict, key: str) -> str:
    """``key``'s value in a run's config; a key its config lacks is an option added after the run,
    which ran as that option's default (options are added off by default)."""
    value = OmegaConf.select(r["config"], key, default=_ABSENT)
    return default_value(r, key) if value is _ABSENT else as_override(value)


def as_override(value) -> str:
    """A config value as the command line spells it (``false``, not Python's ``False``)."""
    return str(value).lower() if isinstance(value, bool) else str(value)


def default_value(r: dict, key: str) -> str:
    """``key``'s default today for the run's agent and dataset ("–" where there is none)."""
    try:
        return as_override(OmegaConf.select(default_config(r["agent"], r["dataset"]), key, default="–"))
    except DataError:  # an agent or dataset this version does not know
        return "–"


def evaluated_runs(runs: Sequence[str | Path], split: str, max_iteration: int | None = None,
                   evaluation: str | None = None, module_evaluation: str | None = None) -> list[dict]:
    """:func:`best_evaluation` of each run (each run once: :func:`distinct_runs`), refusing one
    whose evaluation has no metrics of ``split``. Each carries its ``run`` path too."""
    evaluated = []
    for run in distinct_runs(runs):
        r = best_evaluation(Path(run), max_iteration, evaluation, module_evaluation)
        if split not in r["splits"]:  # an evaluation still running, or one of other splits: not a row of dashes
            raise DataError(f"no metrics_{split}.json in the evaluation {r['evaluation']} (found: "
                            f"{', '.join(sorted(r['splits'])) or 'none'})", file=str(Path(run) / "eval"))
        evaluated.append({**r, "run": Path(run)})
    return evaluated


def grouped_rows(evaluated: Sequence[dict], budgets: bool = False) -> tuple[dict[tuple, list[dict]], list[int]]:
    """The table's rows: evaluated runs grouped by (dataset, rule, agent, subinstr, features,
    setting, the setting's values), the setting named by what differs from the defaults ("–":
    none); and the indices of the overridden keys whose values differ (a settings column when
    any). With ``budgets``, where a row would hold runs of different ``iterations`` (each its own
    schedule), the budget is a setting (``iterations=1000``) rather than averaged over."""
    # every key some run's command line set, by its value in each run's resolved config (a default
    # spelled out equals the default); the keys whose values differ name the rows' settings
    keys = sorted({k for r in evaluated for k in r["overridden"]})
    if budgets:
        groups, varying = grouped_rows(evaluated)
        if any(len({setting_value(r, "iterations") for r in rs}) > 1 for rs in groups.values()):
            keys = sorted({*keys, "iterations"})
        else:
            return groups, varying
    values = [tuple(setting_value(r, k) for k in keys) for r in evaluated]
    varying = [i for i in range(len(keys)) if len({v[i] for v in values}) > 1]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r, v in zip(evaluated, values):
        setting = " ".join(f"{keys[i]}={v[i]}" for i in varying if v[i] != default_value(r, keys[i])) or "–"
        groups[(r["dataset"], r["rule"], r["agent"], r["subinstr"], r["features"], setting,
                tuple(v[i] for i in varying))].append(r)
    return groups, varying


def results_table(runs: Sequence[str | Path], split: str = "val_unseen",
                  max_iteration: int | None = None, evaluation: str | None = None,
                  module_evaluation: str | None = None) -> str:
    """Markdown: one row per (dataset, FGR4R rule, agent, subinstr, features), mean ± std over
    seeds (population std), and the paper's val unseen SR (Table 1 for R2R, its appendix for R4R;
    the paper reports no val seen column). With ``evaluation``, each run's evaluation folder of that
    name (:func:`best_evaluation`; ``module_evaluation``: for the runs with the module only). The
    dataset and rule columns, SDTW, CLS and the paper's R4R nDTW appear when an R4R run is in the
    table."""
    # without a common cut-off, runs of different budgets are not averaged into one row
    groups, varying = grouped_rows(evaluated_runs(runs, split, max_iteration, evaluation, module_evaluation),
                                   budgets=max_iteration is None)
    r4r = any(key[0] == "r4r" for key in groups)
    columns = COLUMNS + (R4R_COLUMNS if r4r else ())
    head = (["dataset", "rule"] if r4r else []) + ["agent", "module", "features"] + (["settings"] if varying else []) + \
        ["seeds", "best iter (of)"] + [c.upper() for c in columns] + ["paper SR (val unseen)"] + \
        (["paper nDTW"] if r4r else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (dataset, rule, agent, sub, feats, setting, _), rs in sorted(groups.items(), key=lambda g: natural(g[0])):
        cells = ([dataset.upper(), rule] if r4r else []) + [agent, "yes" if sub else "no", feats] + \
            ([f"`{setting}`" if setting != "–" else setting] if varying else []) + \
            [",".join(str(r["seed"]) for r in rs),
             ", ".join(f"{'?' if r['iteration'] is None else r['iteration']} ({r['last_evaluated']})" for r in rs)]
        for c in columns:
            vals = np.array([r["splits"][split][c] for r in rs if c in r["splits"][split]], dtype=float)
            scale = 1.0 if c in ("pl", "ne") else 100.0  # rates as percentages, like the paper
            cells.append(f"{scale * vals.mean():.1f} ± {scale * vals.std():.1f}" if len(vals) > 1
                         else f"{scale * vals.mean():.1f}" if len(vals) else "–")
        if dataset == "r4r":
            paper = PAPER_R4R.get(agent)
            cells += [f"{paper[0][sub]:.1f}", f"{paper[1][sub]:.0f}"] if paper else ["–", "–"]
        else:
            paper = PAPER_SR.get(agent)
            cells.append(f"{paper[1 if sub else 0]:.1f}" if paper else "–")
            cells += ["–"] if r4r else []
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# The small text records of a run that regenerate its rows of the table (no checkpoints, no
# trajectories, no per-step records): what ``keep_run_records`` copies.
RECORD_FILES = ("config.yaml", "run.json", "metrics.jsonl", ".hydra/overrides.yaml")
RECORD_GLOBS = ("eval/*/metrics_*.json", "eval/*/shifts_*.json", "eval/*/pointer_*.json",
                "eval/*/threshold_sweep.json", "eval/*/checkpoint.json")
# and the per-episode outcomes (``episodes_<split>.csv``, about 100 KB an evaluation) of the
# evaluation the table reports, for paired comparisons: not those of every training evaluation


def run_records(run: str | Path, max_iteration: int | None = None, evaluation: str | None = None,
                module_evaluation: str | None = None) -> dict[str, bytes]:
    """A run's records (``RECORD_FILES``, ``RECORD_GLOBS``, and the per-episode files of the
    evaluation that :func:`best_evaluation` reports with ``max_iteration`` and ``evaluation``) by
    their path relative to the run, read into memory; refuses what is not an evaluated training run."""
    run = Path(run)
    reported = best_evaluation(run, max_iteration, evaluation, module_evaluation)["evaluation"]
    names = [n for n in RECORD_FILES if (run / n).is_file()] + \
        sorted(str(p.relative_to(run)) for g in RECORD_GLOBS for p in run.glob(g)) + \
        sorted(str(p.relative_to(run)) for p in (run / "eval" / reported).glob("episodes_*.csv"))
    try:
        return {name: (run / name).read_bytes() for name in names}
    except OSError as exc:
        raise os_error(exc) from None


def write_records(dest: str | Path, records: dict[str, bytes]) -> list[Path]:
    """Write ``records`` (:func:`run_records`) under ``dest``, each file safely
    (:mod:`fgr2r.atomic`) -> the files written."""
    written = []
    for name, data in records.items():
        with atomic_path(Path(dest) / name) as tmp:
            tmp.write_bytes(data)
        written.append(Path(dest) / name)
    return written


def keep_run_records(run: str | Path, dest: str | Path, max_iteration: int | None = None,
                     evaluation: str | None = None) -> list[Path]:
    """Copy a run's records (:func:`run_records`) into ``dest``, keeping their relative paths, so
    that :func:`results_table` gives the same rows from ``dest``. -> the files written."""
    plan = plan_keeping([run], Path(dest).parent, [Path(dest).name], max_iteration, evaluation)
    return write_records(dest, plan[0][2])


def plan_keeping(runs: Sequence[str | Path], into: str | Path, names: Sequence[str] | None = None,
                 max_iteration: int | None = None, evaluation: str | None = None,
                 module_evaluation: str | None = None) -> list[tuple[Path, Path, dict[str, bytes]]]:
    """What ``--keep-into`` writes, checked and read before anything is: (run, destination
    ``into/<name>``, its records: :func:`run_records`) per run, ``name`` the run folder's name (or
    ``names``). Refused
    together, in one :class:`DataError` naming each run: a run that is not an evaluated training
    run; two runs of one name (two experiments' ``seed1``: the second would replace the first); a
    destination that is the run itself, or that holds another run's records (by :func:`run_identity`;
    the same run kept again is updated)."""
    runs = [Path(r) for r in runs]
    names = [r.resolve().name for r in runs] if names is None else list(names)
    problems, plan, by_name = [], [], {}
    for run, name in zip(runs, names):
        dest = Path(into) / name
        try:
            if name in by_name:
                raise DataError(f"has the name of {by_name[name]}, which is kept as {dest} too: rename one of "
                                "the run folders (say, after its experiment), or keep them in two places",
                                file=str(run))
            by_name[name] = run
            records = run_records(run, max_iteration, evaluation, module_evaluation)
            if dest.resolve() == run.resolve():
                raise DataError("the records' destination is the run itself", file=str(dest))
            if (dest / "config.yaml").is_file() and (dest / "metrics.jsonl").is_file() \
                    and run_identity(dest)[1] != run_identity(run)[1]:
                raise DataError(f"{dest} holds the records of another run ({run_identity(dest)[1]}; this run: "
                                f"{run_identity(run)[1]}): not replaced", file=str(run))
            plan.append((run, dest, records))
        except DataError as exc:
            problems.append(str(exc))
    if problems:
        raise DataError(f"--keep-into kept nothing: {len(problems)} of {len(runs)} runs cannot be kept: "
                        + "; ".join(problems))
    return plan
