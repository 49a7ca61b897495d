"""The ``dataset`` config group: R2R (FGR2R with the module) or R4R (FGR4R with the module).

``dataset=r4r`` trains on R4R train joined from the R2R train split (with ``subinstr=true``:
FGR4R joined from the training sub-instruction file, released or generated, by
``dataset.rule``) and evaluates on R4R joined from the validation splits (FGR4R from the
released FGR2R ones). A split under the data root (``R4R/R4R_<split>.json``,
``FGR4R/FGR4R_<split>[_proposed].json``) is read as it is when present, except FGR4R train, which
always follows the training sub-instruction file; otherwise a split is generated once into the
cache (:func:`fgr2r.data.fgr4r.cached_r4r_file`). Without the module the rule does not
matter: the episodes are R4R's.

R4R val_unseen has 45,234 instructions: during training each evaluation split is a fixed,
seeded subset (:func:`eval_subset`, ``dataset.eval_subset`` instructions), and after training the
best checkpoint is evaluated on the whole splits (``dataset.final_full_eval``).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from fgr2r.data.episodes import Episode, load_fgr2r, load_r2r, split_file
from fgr2r.data.graph import NavGraph


def dataset_name(cfg: DictConfig) -> str:
    """``r2r`` or ``r4r`` (configs written before the group existed are R2R)."""
    return str(OmegaConf.select(cfg, "dataset.name", default="r2r"))


def derive_dataset(cfg: DictConfig, log: Callable = print) -> None:
    """The dataset's part of the one derivation step (``cfg`` open): R4R's instruction positions,
    decoding steps and, for an agent with a progress monitor, the progress target's floor replace
    the agent's R2R ones."""
    if dataset_name(cfg) != "r4r":  # dataset.* values are checked before, by the schema's rules
        return
    ds = cfg.dataset
    if ds.speaker is not None:
        if ds.rule != "proposed":
            raise ValueError("dataset.speaker writes the proposed rule's connector sub-instructions: set "
                             "dataset.rule=proposed")
        ds.speaker = str(Path(ds.speaker).resolve())
    params = cfg.agent.params
    steps = int(ds.max_steps) if ds.max_steps is not None else 2 * int(params.max_steps)
    log(f"R4R: agent.params.max_length {params.max_length} -> {ds.max_length}, max_steps {params.max_steps} -> "
        f"{steps} (dataset.max_length, dataset.max_steps)")
    params.max_length, params.max_steps = int(ds.max_length), steps
    if "progress_floor" in params and ds.progress_floor is not None:
        log(f"R4R: agent.params.progress_floor {params.progress_floor} -> {ds.progress_floor} (dataset.progress_floor)")
        params.progress_floor = float(ds.progress_floor)


def r4r_split(cfg: DictConfig, split: str, graph: NavGraph, fgr2r_source: str | Path | None = None,
              log: Callable = print) -> Path:
    """The R4R file of ``split`` (FGR4R with the module; ``fgr2r_source`` overrides the FGR2R
    file it is joined from)."""
    from fgr2r.data.fgr4r import cached_r4r_file, fgr4r_file

    root, ds = Path(cfg.data.root), cfg.dataset
    if not cfg.subinstr:
        present, source = split_file("r4r", split, root), split_file("r2r", split, root)
    elif fgr2r_source is None:
        present, source = fgr4r_file(split, ds.rule, root), split_file("fgr2r", split, root)
    else:  # training: always joined from the training sub-instruction file
        present, source = None, Path(fgr2r_source)
    if present is not None and present.exists() and _present_fits(present, cfg, log):
        return present

    def describer_from_speaker(checkpoint: str):  # loads the speaker only when the file is generated
        from fgr2r.run.speaker_io import speaker_describer

        return speaker_describer(checkpoint, str(root))

    return cached_r4r_file(source, split, fine_grained=bool(cfg.subinstr), rule=str(ds.rule), speaker=ds.speaker,
                           speaker_describer=describer_from_speaker, distance_threshold=float(ds.distance_threshold),
                           graph=graph, root=root, log=log)


def _present_fits(file: Path, cfg: DictConfig, log: Callable) -> bool:
    """A split file under the data root is the run's when its recorded settings
    (:func:`fgr2r.data.r4r.settings_of`) are the run's; a file without them is taken only for
    R4R at the published 3.0 m (the released R4R files have none). Otherwise the split is
    generated into the cache with the run's settings, and the log says why."""
    from fgr2r.data.episodes import read_items
    from fgr2r.data.r4r import R4R_DISTANCE_THRESHOLD, r4r_settings, settings_of
    from fgr2r.paths import file_sha256

    ds = cfg.dataset
    wanted = r4r_settings(float(ds.distance_threshold), bool(cfg.subinstr), str(ds.rule),
                          file_sha256(ds.speaker) if cfg.subinstr and ds.speaker else None)
    found = settings_of(read_items(file))
    if found == wanted or (found is None and not cfg.subinstr and wanted["distance_threshold"] == R4R_DISTANCE_THRESHOLD):
        return True
    shown = "no recorded settings" if found is None else \
        ", ".join(f"{k}={found.get(k)}" for k in wanted if found.get(k) != wanted[k]) or str(found)
    log(f"{file}: {shown}, not this run's ({', '.join(f'{k}={v}' for k, v in wanted.items())}); "
        "generating the split with the run's settings into the cache instead")
    return False


def load_r4r_episodes(cfg: DictConfig, split: str, graph: NavGraph, fgr2r_source: str | Path | None = None,
                      train: bool = False, log: Callable = print, file: Path | None = None) -> list[Episode]:
    """R4R (FGR4R) episodes of ``split`` from ``file`` (default: the step :func:`r4r_split`);
    training merges single-viewpoint sub-paths (the paper's rule, as on R2R)."""
    file = r4r_split(cfg, split, graph, fgr2r_source, log) if file is None else file
    if not cfg.subinstr:
        return load_r2r(split, cfg.data.root, graph, file=file)
    return load_fgr2r(split, cfg.data.root, graph, file=file, merge_single_viewpoint=train, require_fine_grained=True)


def eval_subset(episodes: Sequence[Episode], k: int | None, seed: int = 0) -> list[Episode]:
    """The fixed evaluation subset: the ``k`` episodes whose ``sha1(f"{seed}:{instr_id}")`` are
    smallest, in their original order (all when ``k`` is None or covers them). It depends only on
    the instr_ids, so R4R and FGR4R of a split (the same ids) give the same subset."""
    if k is None or k >= len(episodes):
        return list(episodes)
    digest = [hashlib.sha1(f"{seed}:{e.instr_id}".encode()).hexdigest() for e in episodes]
    keep = set(sorted(range(len(episodes)), key=digest.__getitem__)[:k])
    return [e for i, e in enumerate(episodes) if i in keep]
