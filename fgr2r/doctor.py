"""``python -m fgr2r.doctor [--data-dir DIR]``: what this machine has for fgr2r, and how to get
what is missing.

Checks, each a line ``ok`` / ``missing`` / ``bad`` / ``note`` with what was found and, when
missing or bad, the command that gets it (``bad``: a file that is there but empty or not what
its name says, e.g. a truncated download; a cache that cannot be written): torch and the device, the data root (graphs, R2R, FGR2R, objects,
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
    status: str  # ok | missing | bad | note
    detail: str
    hint: str = ""


def _count(directory: Path, pattern: str) -> int:
    return len(list(directory.glob(pattern))) if directory.is_dir() else 0


def _fault(path: Path, item_key: str | None = None) -> str | None:
    """Why the JSON data file ``path`` is unusable (empty, not JSON, not a list; with
    ``item_key``, an item without that key), or None when it reads."""
    from fgr2r.errors import DataError, read_json

    try:
        if path.stat().st_size == 0:
            return "empty (0 bytes)"
        data = read_json(path)
    except (DataError, OSError) as exc:
        return str(exc).removeprefix(f"{path}: ")
    if not isinstance(data, (list, dict)) or not data:
        return "not a non-empty JSON list or object"
    if item_key is not None and not (isinstance(data, list) and all(isinstance(i, dict) and item_key in i for i in data)):
        return f"expected a list of objects with '{item_key}'"
    return None


def _group(name: str, files: list[Path], expected: int, detail: str, hint: str, item_key: str | None = None) -> Check:
    """One data group: ``ok`` when all ``expected`` files are there and read, ``bad`` when one of
    them does not read (the first is named), else ``missing``."""
    faults = [(f, why) for f in files if (why := _fault(f, item_key)) is not None]
    if faults:
        first, why = faults[0]
        return Check(name, "bad", f"{len(faults)} of {len(files)} files unusable, e.g. {first}: {why}", hint)
    return Check(name, "ok" if len(files) == expected else "missing", detail, "" if len(files) == expected else hint)


def cache_check() -> Check:
    """The cache folder can be created and written (generated files go there)."""
    import os

    from fgr2r.paths import CACHE_ENV

    try:
        folder = cache_dir()
        probe = folder / f".doctor-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        where = exc.filename or os.environ.get(CACHE_ENV) or "~/.cache/fgr2r"
        return Check("cache", "bad", f"{where}: {exc.strerror or exc}; shortest paths, generated sub-instructions "
                     "and R4R splits cannot be written", f"set ${CACHE_ENV} to a writable folder")
    return Check("cache", "ok", f"{folder} (writable)")


def data_checks(root: Path) -> list[Check]:
    """The data root's groups, as ``python -m fgr2r.download`` lays them out."""
    get = f"python -m fgr2r.download --data-dir {root}"
    checks = []
    graphs = sorted((root / "connectivity").glob("*_connectivity.json")) if (root / "connectivity").is_dir() else []
    checks.append(_group("navigation graphs", graphs, NUM_SCANS,
                         f"{len(graphs)}/{NUM_SCANS} scans in {root / 'connectivity'}", get, item_key="image_id"))
    r2r = [s for s in R2R_SPLITS if (root / "R2R" / f"R2R_{s}.json").is_file()]
    checks.append(_group("R2R", [root / "R2R" / f"R2R_{s}.json" for s in r2r], len(R2R_SPLITS),
                         f"splits: {', '.join(r2r) or 'none'}", get, item_key="path_id"))
    fine = [s for s in ("val_seen", "val_unseen") if (root / "FGR2R" / f"FGR2R_{s}.json").is_file()]
    checks.append(_group("FGR2R validation", [root / "FGR2R" / f"FGR2R_{s}.json" for s in fine], 2,
                         f"splits: {', '.join(fine) or 'none'}", get, item_key="path_id"))
    if (root / "FGR2R" / "FGR2R_train.json").is_file() and (why := _fault(root / "FGR2R" / "FGR2R_train.json")):
        checks.append(Check("FGR2R train", "bad", f"{root / 'FGR2R' / 'FGR2R_train.json'}: {why}", f"{get} --only FGR2R"))
    elif (root / "FGR2R" / "FGR2R_train.json").is_file():
        checks.append(Check("FGR2R train", "ok", "released sub-instructions and sub-paths"))
    else:
        checks.append(Check("FGR2R train", "note", "absent: subinstr=true trains on sub-instructions from the "
                            "chunker and sub-paths from the aligner (generated once, cached)",
                            f"{get} --only FGR2R  (or python -m fgr2r.align --make-train)"))
    objects = sorted((root / "objects").glob("*_objects.json")) if (root / "objects").is_dir() else []
    checks.append(_group("object annotations", objects, NUM_SCANS, f"{len(objects)}/{NUM_SCANS} scans in "
                         f"{root / 'objects'} (the object features are built from them)", get))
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
    checks = software_checks() + data_checks(root) + [cache_check()]
    real = all(c.status == "ok" for c in checks if c.name in ("navigation graphs", "R2R"))
    lines = [f"data root: {root.resolve()} ({'real data' if real else 'no real data: training uses the synthetic world'})",
             ""]
    width = max(len(c.name) for c in checks)
    for c in checks:
        lines.append(f"{c.status:7s} {c.name:{width}s}  {c.detail}")
        if c.hint:
            lines.append(f"{'':7s} {'':{width}s}  -> {c.hint}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.doctor", description=__doc__.split("\n\n")[0])
    parser.add_argument("--data-dir", default=None, help="data root (default: $FGR2R_DATA or ./data)")
    args = parser.parse_args(argv)
    return run_command(lambda: print(report(data_root(args.data_dir))))


if __name__ == "__main__":
    sys.exit(main())
