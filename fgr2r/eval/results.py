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
import re
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from fgr2r.atomic import write_text
from fgr2r.errors import DataError, read_json
from fgr2r.train.config import compose, read_run_config
from fgr2r.train.logger import read_metrics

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
                          "iterations", "eval_every", "log_every", "dataset.final_full_eval",
                          "agent", "subinstr", "features", "features.kind", "dataset", "dataset.name", "dataset.rule"})
_ABSENT = object()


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


def best_evaluation(run: Path, max_iteration: int | None = None, evaluation: str | None = None) -> dict:
    """The run's config and its metrics per split at the best iteration (≤ ``max_iteration``);
    with ``evaluation``, those of the run's one evaluation folder ``eval/*_<evaluation>`` instead
    (a checkpoint evaluated with other settings, e.g. ``min_steps-2``, ``oracle_shift``)."""
    for name in ("config.yaml", "metrics.jsonl"):
        if not (run / name).is_file():
            raise DataError("not a training run directory (missing file)", file=str(run / name))
    cfg = read_run_config(run / "config.yaml", ("select.split", "select.metric", "agent.name", "subinstr",
                                                "features.kind", "seed"))
    key = f"{cfg.select.split}/{cfg.select.metric}"
    history = read_metrics(run / "metrics.jsonl")
    rows = [r for r in history if key in r]
    if max_iteration is not None:
        rows = [r for r in rows if r["iteration"] <= max_iteration]
    if not rows:
        bound = f" at or before iteration {max_iteration}" if max_iteration is not None else ""
        raise DataError(f"no evaluation logged for {key}{bound}", file=str(run / "metrics.jsonl"))
    lower = cfg.select.metric in ("ne", "pl")
    best = (min if lower else max)(rows, key=lambda r: r[key])
    last = max(r["iteration"] for r in rows)
    folder, iteration = run / "eval" / f"iter{best['iteration']:06d}", best["iteration"]
    if evaluation is not None:
        found = sorted(p for p in (run / "eval").glob(f"*_{evaluation}") if p.is_dir())
        if len(found) != 1:
            raise DataError(f"expected one evaluation folder eval/*_{evaluation} (python -m fgr2r.eval ckpt=... "
                            f"writes it), found {len(found)}", file=str(run / "eval"))
        folder, iteration = found[0], evaluated_iteration(found[0], history, key, lower)
        if max_iteration is not None and iteration is not None and iteration > max_iteration:
            raise DataError(f"the evaluation {folder.name} is of the checkpoint at iteration {iteration}, after "
                            f"--max-iteration {max_iteration}: not a run at that budget", file=str(folder))
    splits = {p.stem[len("metrics_"):]: read_json(p) for p in folder.glob("metrics_*.json")}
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
        iteration = read_json(folder / "checkpoint.json").get("iteration")
        if isinstance(iteration, int):
            return iteration
    name = folder.name
    if re.match(r"iter\d{6}(_|$)", name):
        return int(name[4:10])
    if name.startswith("best_"):
        evaluated = [r for r in history if key in r]
        return (min if lower else max)(evaluated, key=lambda r: r[key])["iteration"] if evaluated else None
    if name == "last" or name.startswith("last_"):
        return max((r["iteration"] for r in history if "iteration" in r), default=None)
    return None


@functools.lru_cache(maxsize=None)
def default_config(agent: str, dataset: str):
    """Today's composed defaults for an agent and dataset (Hydra, no data read)."""
    return compose([f"agent={agent}", f"dataset={dataset}"])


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


def results_table(runs: Sequence[str | Path], split: str = "val_unseen",
                  max_iteration: int | None = None, evaluation: str | None = None) -> str:
    """Markdown: one row per (dataset, FGR4R rule, agent, subinstr, features), mean ± std over
    seeds (population std), and the paper's val unseen SR (Table 1 for R2R, its appendix for R4R;
    the paper reports no val seen column). With ``evaluation``, each run's evaluation folder of that
    name (:func:`best_evaluation`). The dataset and rule columns, SDTW, CLS and the paper's R4R
    nDTW appear when an R4R run is in the table."""
    evaluated = []
    for run in runs:
        r = best_evaluation(Path(run), max_iteration, evaluation)
        if split not in r["splits"]:  # an evaluation still running, or one of other splits: not a row of dashes
            raise DataError(f"no metrics_{split}.json in the evaluation {r['evaluation']} (found: "
                            f"{', '.join(sorted(r['splits'])) or 'none'})", file=str(Path(run) / "eval"))
        evaluated.append(r)
    # every key some run's command line set, by its value in each run's resolved config (a default
    # spelled out equals the default); the keys whose values differ name the rows' settings
    keys = sorted({k for r in evaluated for k in r["overridden"]})
    values = [tuple(setting_value(r, k) for k in keys) for r in evaluated]
    varying = [i for i in range(len(keys)) if len({v[i] for v in values}) > 1]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r, v in zip(evaluated, values):  # named by what differs from the defaults ("–": none)
        setting = " ".join(f"{keys[i]}={v[i]}" for i in varying if v[i] != default_value(r, keys[i])) or "–"
        groups[(r["dataset"], r["rule"], r["agent"], r["subinstr"], r["features"], setting,
                tuple(v[i] for i in varying))].append(r)
    r4r = any(key[0] == "r4r" for key in groups)
    columns = COLUMNS + (R4R_COLUMNS if r4r else ())
    head = (["dataset", "rule"] if r4r else []) + ["agent", "module", "features"] + (["settings"] if varying else []) + \
        ["seeds", "best iter (of)"] + [c.upper() for c in columns] + ["paper SR (val unseen)"] + \
        (["paper nDTW"] if r4r else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (dataset, rule, agent, sub, feats, setting, _), rs in sorted(groups.items()):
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
# trajectories, no per-step records; the per-episode outcomes, for paired comparisons): what
# ``keep_run_records`` copies.
RECORD_FILES = ("config.yaml", "run.json", "metrics.jsonl", ".hydra/overrides.yaml")
RECORD_GLOBS = ("eval/*/metrics_*.json", "eval/*/episodes_*.csv", "eval/*/shifts_*.json", "eval/*/pointer_*.json",
                "eval/*/threshold_sweep.json", "eval/*/checkpoint.json")


def keep_run_records(run: str | Path, dest: str | Path) -> list[Path]:
    """Copy a run's records (``RECORD_FILES``, ``RECORD_GLOBS``) into ``dest``, keeping their
    relative paths, so that :func:`results_table` gives the same rows from ``dest``. Each file is
    written safely (:mod:`fgr2r.atomic`). -> the files written."""
    run, dest = Path(run), Path(dest)
    best_evaluation(run)  # refuses what is not an evaluated training run
    if dest.resolve() == run.resolve():
        raise DataError("the records' destination is the run itself", file=str(dest))
    names = [n for n in RECORD_FILES if (run / n).is_file()] + \
        sorted(str(p.relative_to(run)) for g in RECORD_GLOBS for p in run.glob(g))
    written = []
    for name in names:
        target = dest / name
        target.parent.mkdir(parents=True, exist_ok=True)
        written.append(write_text(target, (run / name).read_text()))
    return written
