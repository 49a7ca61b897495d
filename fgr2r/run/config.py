"""The one derivation step from a composed config to the frozen config a run uses.

Composition (Hydra, or :func:`compose` from a notebook) gives the raw tree; :func:`derive`
fills what depends on the machine and the data (device, data root and source, iteration and
batch defaults, run directory), checks the combinations, and returns a read-only copy. Nothing
reads a config before this step, and nothing writes one after it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf, open_dict

from fgr2r.conf import schema
from fgr2r.devices import resolve_device
from fgr2r.errors import DataError, os_error, read_json
from fgr2r.options import Check, check_value
from fgr2r.paths import data_root, file_sha256
from fgr2r.perf import choose_threads
from fgr2r.run.datasets import derive_dataset
from fgr2r.run.folders import choose_run_dir

CONFIG_DIR = Path(__file__).resolve().parents[1] / "conf"


def compose(overrides: Sequence[str] = (), config_name: str = "train") -> DictConfig:
    """The composed (not yet derived) config, as ``python -m fgr2r.train OVERRIDES`` would see it.
    An override Hydra cannot apply (an unknown group choice or key, bad syntax) is one
    :class:`DataError`; an unknown choice lists the known ones."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException, MissingConfigException

    if GlobalHydra.instance().is_initialized():
        GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
            return hydra_compose(config_name=config_name, overrides=list(overrides))
    except MissingConfigException as exc:
        group, _, choice = str(exc.missing_cfg_file or "").partition("/")
        if exc.options is None or not choice:
            raise DataError(_first_lines(str(exc)), file=config_name + ".yaml") from None
        raise DataError(f"unknown choice {group}={choice}; known: {', '.join(sorted(exc.options))}",
                        field=group) from None
    except HydraException as exc:  # unknown key, bad override syntax
        raise DataError(f"bad override: {_first_lines(str(exc))}") from None


def _first_lines(message: str) -> str:
    """Hydra's several-line message as one line (its search-path listing dropped)."""
    lines = [ln.strip() for ln in message.split("Config search path")[0].splitlines() if ln.strip()]
    return " ".join(lines)


# ---------------------------------------------------------------------------------- checks
# The type and range of every setting a user sets: dotted key -> Check (what passes, and the
# same in words), from the schema (fgr2r.conf.schema), where each option is declared once. A key
# missing from the config (another agent's) is skipped.
Rule = Check

TRAIN_RULES: dict[str, Check] = schema.rules(schema.TRAIN_NODES)
EVAL_RULES: dict[str, Check] = schema.rules(schema.EVAL_NODES)
SPEAKER_RULES: dict[str, Check] = schema.rules(schema.SPEAKER_NODES)
_ABSENT = object()


def check_config(cfg: DictConfig, rules: dict[str, Rule]) -> None:
    """Refuse a setting of the wrong type or range (``subinstr=flase``, ``iterations=-5``,
    ``batch_size=0``, ``seed=abc``, ``device=tpu``) and any NaN or infinite number anywhere, as
    one :class:`DataError` naming the key; the commands' derivations all call this first."""
    agent = OmegaConf.select(cfg, "agent.name", default=None)
    params = schema.backbone_rules(agent) if isinstance(agent, str) else {}  # each backbone's own
    for key, check in {**rules, **params}.items():
        value = OmegaConf.select(cfg, key, default=_ABSENT, throw_on_missing=False)  # absent or ???: skipped
        if value is not _ABSENT:
            check_value(key, value, check)
    for key, value in _leaves(OmegaConf.to_container(cfg, resolve=False)):
        if isinstance(value, float) and not math.isfinite(value):
            raise DataError(f"got {value}; expected a finite number", field=key)


def _leaves(tree, key: str = ""):
    """(dotted key, value) of every leaf of a plain config tree."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from _leaves(v, f"{key}.{k}" if key else str(k))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from _leaves(v, f"{key}[{i}]")
    else:
        yield key, tree


def check_overrides(overrides: Sequence[str], config_name: str, rules: dict[str, Rule]) -> int:
    """For a Hydra entry point, before ``@hydra.main`` runs: compose ``overrides`` and check them;
    bad ones are one line on stderr and the return value 2 (0 when fine). Sweeps (``-m``,
    ``a=1,2``), Hydra's own flags (``--cfg``, ``--config-name``) and its ``hydra.*`` settings are left
    to Hydra; the derivation checks the values again in any case."""
    from fgr2r.errors import run_command

    if any(o.startswith("-") for o in overrides):
        return 0
    plain = [o for o in overrides if not o.lstrip("+~").startswith(("hydra.", "hydra/"))]
    if any(_is_sweep(o) for o in plain):
        return 0
    return run_command(lambda: check_config(compose(plain, config_name), rules))


def hydra_entry(main: Callable[[], None], config_name: str, rules: dict[str, Rule]) -> None:
    """Run a ``@hydra.main`` function from ``python -m``: a bad override is one line and exit 2
    first (Hydra itself would print several lines and exit 1)."""
    import sys

    if code := check_overrides(sys.argv[1:], config_name, rules):
        sys.exit(code)
    main()


def _is_sweep(override: str) -> bool:
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        return OverridesParser.create().parse_override(override).is_sweep_override()
    except HydraException:
        return False  # compose reports the syntax error


def real_data_present(root: Path) -> bool:
    return (root / "connectivity").is_dir() and (root / "R2R" / "R2R_train.json").exists()


def resolve_data(data: DictConfig, log=print) -> tuple[Path, str]:
    """``data.root`` / ``data.source`` (``auto | real | synthetic``) -> (data root, ``real`` or
    ``synthetic``); the synthetic world (``data.synthetic_seed``) is generated on first use.
    Shared by every derivation (the follower's, the speaker's)."""
    root = data_root(data.root).resolve()
    source = data.source  # one of auto, real, synthetic: checked with the rules
    if source == "auto":
        source = "real" if real_data_present(root) else "synthetic"
    if source == "real":
        if not real_data_present(root):
            raise DataError("data.source=real but no R2R data here; get it with "
                            f"`python -m fgr2r.download --data-dir {root}`", file=str(root))
        log(f"data: the real R2R data in {root}")
        return root, source
    from fgr2r.data.synthetic import synthetic_data_root

    synthetic = synthetic_data_root(seed=int(data.synthetic_seed))
    log(f"data: the synthetic world in {synthetic} (no R2R data under {data_root(data.root)}; "
        "get it with `python -m fgr2r.download`)")
    return synthetic, source


def start_derivation(cfg: DictConfig, log=print, rules: dict[str, Rule] | None = None) -> tuple[DictConfig, bool]:
    """The part every run's derivation shares -> (a copy of ``cfg``, fresh). Not derived yet
    (fresh): the settings checked (:func:`check_config` with ``rules``, the follower's by
    default), ``device``, ``data.root`` and ``data.source`` resolved, the rest still to fill.
    Derived already: the copy, read-only, to be returned as it is."""
    cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    if OmegaConf.select(cfg, "_derived", default=False):
        OmegaConf.set_readonly(cfg, True)
        return cfg, False
    check_config(cfg, TRAIN_RULES if rules is None else rules)
    with open_dict(cfg):
        cfg.device = resolve_device(str(cfg.device))
        root, source = resolve_data(cfg.data, log)
        cfg.data.root, cfg.data.source = str(root), source
    return cfg, True


def finish_derivation(cfg: DictConfig) -> DictConfig:
    """Mark ``cfg`` derived and freeze it: configs are read-only after their one derivation."""
    with open_dict(cfg):
        cfg._derived = True
    OmegaConf.set_readonly(cfg, True)
    return cfg


def synthetic_sizes(agent: DictConfig, log=print) -> None:
    """On the synthetic world (``data.synthetic_sizes=small``), each of ``agent.synthetic_params``
    replaces the same key of ``agent.params`` where that is still the official value (the default of
    the backbone's dataclass, ``fgr2r.conf.schema.BACKBONE_NODES``): the official sizes on a 64-dimensional toy world cost 2 s an
    update on 2 cores, and a size given on the command line stays as given."""
    small = OmegaConf.select(agent, "synthetic_params", default=None)
    if not small:
        return
    node = schema.BACKBONE_NODES.get(str(agent.name))
    official = schema.defaults_of(node.cls) if node is not None else {}
    replaced = []
    for key, value in small.items():
        if key not in agent.params:
            raise DataError(f"names '{key}', which agent.params does not have", field=f"agent.synthetic_params.{key}")
        if key not in official or agent.params[key] == official[key]:
            replaced.append(f"agent.params.{key}={value}")
            agent.params[key] = value
    if replaced:
        log(f"synthetic world: {', '.join(replaced)} (data.synthetic_sizes=small; official keeps the agent's sizes)")


def derive(cfg: DictConfig, log=print) -> DictConfig:
    """Fill the run-time values and freeze. ``log`` receives one line per decision worth knowing."""
    cfg, fresh = start_derivation(cfg, log)
    if not fresh:
        return cfg
    source = cfg.data.source
    with open_dict(cfg):
        derive_dataset(cfg, log)
        if OmegaConf.select(cfg, "init_from", default=None) is not None:
            cfg.init_from = str(Path(cfg.init_from).resolve())
        augment = OmegaConf.select(cfg, "augment.file", default=None)
        if augment is not None:
            cfg.augment.file = str(Path(augment).resolve())
        if cfg.iterations is None:
            cfg.iterations = int(cfg.agent.iterations if source == "real" else cfg.data.synthetic_iterations)
            if augment is not None:  # pre-training on train + augmented, then the agent's own schedule
                cfg.iterations += int(cfg.augment.pretrain_iterations)
        synthetic_lr = OmegaConf.select(cfg, "data.synthetic_lr", default=None)
        if source == "synthetic" and synthetic_lr is not None and "optimizer" in cfg.agent:
            log(f"synthetic world: agent.optimizer.lr={synthetic_lr} (data.synthetic_lr; null keeps the agent's "
                f"{cfg.agent.optimizer.lr})")
            cfg.agent.optimizer.lr = float(synthetic_lr)
        if source == "synthetic" and OmegaConf.select(cfg, "data.synthetic_sizes", default="official") == "small":
            synthetic_sizes(cfg.agent, log)
        if cfg.batch_size is None:
            cfg.batch_size = int(cfg.agent.batch_size if source == "real" else cfg.data.synthetic_batch_size)
        if cfg.eval_every is None:
            cfg.eval_every = int(cfg.agent.eval_every) if source == "real" else max(1, cfg.iterations // 4)
        cfg.run_dir, cfg.resume = choose_run_dir(cfg, log)  # fgr2r.run.folders: names, resume=true|auto
        if cfg.threads is None:  # the free cores (fgr2r.perf), so that training does not collapse under load
            cfg.threads = choose_threads(log, int(os.environ.get("LOCAL_WORLD_SIZE", 1)))
        if cfg.resume and cfg.subinstr and cfg.data.train_subinstr == "auto":
            pinned = pinned_train_subinstr(Path(cfg.run_dir))
            if pinned is not None:
                log(f"resume: training sub-instructions from the run's own file {pinned} (run.json; "
                    "data.train_subinstr=generated or a path overrides)")
                cfg.data.train_subinstr = pinned
        if cfg.select.split not in cfg.eval_splits:
            raise ValueError(f"select.split={cfg.select.split} is not among eval_splits={list(cfg.eval_splits)}")
    return finish_derivation(cfg)


def evaluates_at(cfg: DictConfig, iteration: int) -> bool:
    """Whether a derived run (follower or speaker) evaluates after update ``iteration``: every
    ``eval_every`` updates and at its last one."""
    return iteration % cfg.eval_every == 0 or iteration == cfg.iterations


def read_run_config(path: str | os.PathLike, keys: Sequence[str] = ()) -> DictConfig:
    """A run's ``config.yaml`` for the tools that read finished runs (results, curves, plots): a
    missing or malformed file, or one without one of the dotted ``keys`` the reader needs, is one
    :class:`DataError` naming it."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise DataError("not a training run directory (no config.yaml)", file=str(path))
    try:
        cfg = OmegaConf.load(path)
    except (yaml.YAMLError, UnicodeDecodeError, ValueError) as exc:
        raise DataError(f"not a readable YAML config ({type(exc).__name__})", file=str(path)) from None
    except OSError as exc:
        raise os_error(exc, path) from None
    if not isinstance(cfg, DictConfig):
        raise DataError("expected a mapping of settings", file=str(path))
    for key in keys:
        if OmegaConf.select(cfg, key, default=_ABSENT) is _ABSENT:
            raise DataError("missing key", file=str(path), field=key)
    return cfg


def pinned_train_subinstr(run_dir: Path) -> str | None:
    """The training sub-instruction file a run in ``run_dir`` trained on (its run.json), so that a
    resumed run keeps its data when the chunker, the aligner or the released files have changed
    since; None for a new run. The file must still be there, with the same content."""
    meta_path = run_dir / "run.json"
    if not meta_path.exists():
        return None
    meta = read_json(meta_path)
    if not isinstance(meta, dict):
        raise DataError("expected a JSON object", file=str(meta_path))
    file = meta.get("train_subinstr_file")
    if file is None:
        return None
    if not Path(file).is_file():
        raise DataError(f"the run trained on {file}, which is gone; resume with data.train_subinstr=generated "
                        "(or a path) to continue on other sub-instructions", file=str(meta_path),
                        field="train_subinstr_file")
    expected = meta.get("train_subinstr_sha256")
    if expected is not None and file_sha256(file) != expected:
        raise DataError(f"{file} has changed since the run trained on it; resume with data.train_subinstr="
                        "generated (or a path) to continue on other sub-instructions", file=str(meta_path),
                        field="train_subinstr_sha256")
    return file


def world_info() -> tuple[int, int]:
    """(rank, world size) from torchrun's environment (0, 1 without it)."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))
