"""``python -m fgr2r.doctor [--data-dir DIR]``: what this machine has for fgr2r, and how to get
what is missing.

Checks, each a line ``ok`` / ``missing`` / ``note`` with what was found and, when missing, the
command that gets it: torch and the device, the data root (graphs, R2R, FGR2R, objects,
features; the synthetic world is used when the real data is absent), the cache, and the two
parser backends of the chunker (spaCy with its model, Stanza with local English models). It
never downloads or changes anything. Exit code 0 (the report is information; training runs on
whatever is there).
"""

from __future__ import annotations

import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path

from fgr2r.errors import ArgumentParser, run_command
from fgr2r.paths import cache_dir, data_root

R2R_SPLITS = ("train", "val_seen", "val_unseen", "test")
NUM_SCANS = 90  # Matterport3D scans with navigation graphs


@dataclass(frozen=True)
class Check:
    name: str
    status: str  # ok | missing | note
    detail: str
    hint: str = ""


def _count(directory: Path, pattern: str) -> int:
    return len(list(directory.glob(pattern))) if directory.is_dir() else 0


def data_checks(root: Path) -> list[Check]:
    """The data root's groups, as ``python -m fgr2r.download`` lays them out."""
    get = f"python -m fgr2r.download --data-dir {root}"
    checks = []
    graphs = _count(root / "connectivity", "*_connectivity.json")
    checks.append(Check("navigation graphs", "ok" if graphs == NUM_SCANS else "missing",
                        f"{graphs}/{NUM_SCANS} scans in {root / 'connectivity'}", "" if graphs == NUM_SCANS else get))
    r2r = [s for s in R2R_SPLITS if (root / "R2R" / f"R2R_{s}.json").is_file()]
    checks.append(Check("R2R", "ok" if len(r2r) == len(R2R_SPLITS) else "missing",
                        f"splits: {', '.join(r2r) or 'none'}", "" if len(r2r) == len(R2R_SPLITS) else get))
    fine = [s for s in ("val_seen", "val_unseen") if (root / "FGR2R" / f"FGR2R_{s}.json").is_file()]
    checks.append(Check("FGR2R validation", "ok" if len(fine) == 2 else "missing",
                        f"splits: {', '.join(fine) or 'none'}", "" if len(fine) == 2 else get))
    if (root / "FGR2R" / "FGR2R_train.json").is_file():
        checks.append(Check("FGR2R train", "ok", "released sub-instructions and sub-paths"))
    else:
        checks.append(Check("FGR2R train", "note", "absent: subinstr=true trains on sub-instructions from the "
                            "chunker and sub-paths from the aligner (generated once, cached)",
                            f"{get} --only FGR2R  (or python -m fgr2r.align --make-train)"))
    objects = _count(root / "objects", "*_objects.json")
    checks.append(Check("object annotations", "ok" if objects == NUM_SCANS else "missing",
                        f"{objects}/{NUM_SCANS} scans in {root / 'objects'} (the object features are built from them)",
                        "" if objects == NUM_SCANS else get))
    store = root / "features" / "ResNet-152-imagenet"
    tsv = root / "features" / "ResNet-152-imagenet.tsv"
    if (store / "features.npy").is_file():
        checks.append(Check("ResNet-152 features", "ok", f"converted store {store} (features=resnet152)"))
    elif tsv.is_file():
        checks.append(Check("ResNet-152 features", "note", f"{tsv} is not converted yet",
                            f"python -m fgr2r.features convert-tsv {tsv} {store}"))
    else:
        checks.append(Check("ResNet-152 features", "note", "absent: training uses the object features "
                            "(features=objects, the default)", f"{get} --features"))
    return checks


def software_checks() -> list[Check]:
    import torch

    checks = [Check("torch", "ok", f"{torch.__version__}, {torch.get_num_threads()} CPU threads")]
    if torch.cuda.is_available():
        names = ", ".join(torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count()))
        checks.append(Check("device", "ok", f"CUDA: {names} (device=auto picks it)"))
    else:
        checks.append(Check("device", "note", "no CUDA device: training runs on the CPU (device=auto)"))
    checks.append(_spacy_check())
    checks.append(_stanza_check())
    for module, what in (("tensorboard", "TensorBoard events"), ("matplotlib", "pictures")):
        found = importlib.util.find_spec(module) is not None
        checks.append(Check(module, "ok" if found else "missing", what, "" if found else f"pip install {module}"))
    return checks


def _spacy_check() -> Check:
    from fgr2r.text.parsers import SPACY_MODELS, _spacy_install_hint

    if importlib.util.find_spec("spacy") is None:
        return Check("spaCy parser", "missing", "spacy is not installed (the chunker's offline backend)",
                     _spacy_install_hint())
    found = [m for m in SPACY_MODELS if importlib.util.find_spec(m) is not None]
    if not found:
        return Check("spaCy parser", "missing", f"none of the models {', '.join(SPACY_MODELS)} is installed",
                     _spacy_install_hint())
    return Check("spaCy parser", "ok", f"model {found[0]} (python -m fgr2r.chunk --parser spacy)")


def _stanza_check() -> Check:
    from fgr2r.text.parsers import STANZA_PROCESSORS, stanza_model_dir

    if importlib.util.find_spec("stanza") is None:
        return Check("Stanza parser", "missing", "stanza is not installed (the paper's parser family)",
                     "pip install stanza")
    directory = stanza_model_dir()
    if (directory / "resources.json").is_file() and (directory / "en").is_dir():
        return Check("Stanza parser", "ok", f"English models in {directory} (--parser stanza)")
    return Check("Stanza parser", "note", f"no English models in {directory}; fgr2r never downloads them",
                 f"python -c \"import stanza; stanza.download('en', model_dir='{directory}', "
                 f"processors='{STANZA_PROCESSORS}')\" on a machine with network access")


def report(root: Path) -> str:
    checks = software_checks() + data_checks(root)
    real = all(c.status == "ok" for c in checks if c.name in ("navigation graphs", "R2R"))
    lines = [f"data root: {root.resolve()} ({'real data' if real else 'no real data: training uses the synthetic world'})",
             f"cache: {cache_dir()}", ""]
    width = max(len(c.name) for c in checks)
    for c in checks:
        lines.append(f"{c.status:7s} {c.name:{width}s}  {c.detail}")
        if c.hint:
            lines.append(f"{'':7s} {'':{width}s}  -> {c.hint}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.doctor", description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", default=None, help="data root (default: $FGR2R_DATA or ./data)")
    args = parser.parse_args(argv)
    return run_command(lambda: print(report(data_root(args.data_dir))))


if __name__ == "__main__":
    sys.exit(main())
