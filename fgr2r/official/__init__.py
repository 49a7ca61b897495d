"""The official codes' checkpoints as fgr2r models: one :class:`OfficialLayout` per ``--from``.

An official run saves its weights in its own layout: Seq2Seq and Speaker-Follower write one
``state_dict`` file per network (encoder, decoder), Self-Monitoring and EnvDrop one file with a
dict per network (``{"encoder": {"state_dict": ...}, ...}``). A layout knows which files a run
writes (``parts``), the keys each holds, how to rename (and where needed reshape) them into an
fgr2r backbone's or speaker's ``state_dict``, and the config values under which fgr2r computes
what the official model computes (``overrides``). Each backbone's layout lives in a file of its
own in this package and registers itself here; ``python -m fgr2r.convert`` is the command over
:func:`convert`, and ``tests/parity`` checks every layout against outputs of the official code.
"""

from __future__ import annotations

import hashlib
import importlib
import os
import pickle
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from fgr2r.errors import DataError

# the files of this package that define layouts, imported on first use
_LAYOUT_MODULES = ("seq2seq", "speaker_follower", "selfmonitor", "envdrop")
_LAYOUTS: dict[tuple[str, bool], OfficialLayout] = {}


@dataclass(frozen=True)
class VocabOrder:
    """The official vocabulary and fgr2r's order of the same words.

    ``official`` lists the words by their official index; ``words`` is fgr2r's vocabulary
    (the backbone's special tokens first, in fgr2r's order, then the rest as officially);
    ``rows`` (len(words),) long: for each fgr2r index, the official index of the same word, to
    reorder an embedding's (or an output layer's) rows."""

    official: tuple[str, ...]
    words: tuple[str, ...]
    rows: torch.Tensor

    @classmethod
    def of(cls, official: Sequence[str], specials: Sequence[str]) -> VocabOrder:
        official = tuple(official)
        missing = [s for s in specials if s not in official]
        if missing:
            raise DataError(f"the official vocabulary lacks the special tokens {', '.join(missing)}", field="vocab")
        if len(set(official)) != len(official):
            seen: set[str] = set()
            dup = next(w for w in official if w in seen or seen.add(w))
            raise DataError(f"the official vocabulary lists '{dup}' twice", field="vocab")
        words = tuple(specials) + tuple(w for w in official if w not in specials)
        index = {w: i for i, w in enumerate(official)}
        return cls(official, words, torch.tensor([index[w] for w in words], dtype=torch.long))

    def reorder(self, rows: torch.Tensor) -> torch.Tensor:
        """An official (V, ...) tensor indexed by official word ids -> the same in fgr2r's order."""
        if rows.shape[0] != len(self.official):
            raise DataError(f"a vocabulary-sized tensor has {rows.shape[0]} rows, the vocabulary "
                            f"{len(self.official)} words", field="vocab")
        return rows[self.rows]


@dataclass(frozen=True)
class OfficialLayout:
    """How one official code saves a model, and how its weights become fgr2r's.

    ``name`` is the ``--from`` value; ``speaker`` whether this is that code's speaker (else its
    follower); ``agent`` the fgr2r agent config (followers); ``parts`` the files a run writes,
    in command-line order; ``keys`` the keys of each part's ``state_dict``; ``to_fgr2r``
    (official state, vocabulary order) -> the fgr2r backbone's (or speaker's) ``state_dict``,
    official keys prefixed ``<part>.``; ``official_words`` the official vocabulary's words by
    index, from the lines of its vocabulary file (e.g. EnvDrop appends ``<BOS>``);
    ``specials`` fgr2r's special tokens for the model; ``overrides`` the config values under
    which fgr2r computes what the official model computes (``key=value``, as on the command
    line); ``source`` the official repository, commit and files, for the record;
    ``safe_globals`` the classes besides tensors and plain types that an official file pickles
    and a safe load may rebuild (Self-Monitoring saves its ``argparse.Namespace`` of options)."""

    name: str
    speaker: bool
    agent: str
    parts: tuple[str, ...]
    keys: Mapping[str, frozenset[str]]
    to_fgr2r: Callable[[dict[str, torch.Tensor], VocabOrder], dict[str, torch.Tensor]]
    specials: tuple[str, ...]
    official_words: Callable[[list[str]], list[str]] = list
    overrides: tuple[str, ...] = ()
    source: str = ""
    unwrap: Callable[[Any, str], Any] = field(default=lambda obj, part: obj)
    safe_globals: tuple[type, ...] = ()

    @property
    def label(self) -> str:
        return f"{self.name}{' --speaker' if self.speaker else ''}"


def register_layout(layout: OfficialLayout) -> OfficialLayout:
    _LAYOUTS[(layout.name, layout.speaker)] = layout
    return layout


def _load_layouts() -> None:
    for name in _LAYOUT_MODULES:
        try:
            importlib.import_module(f"fgr2r.official.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"fgr2r.official.{name}":
                raise


def known_layouts() -> list[str]:
    _load_layouts()
    return sorted(layout.label for layout in _LAYOUTS.values())


def get_layout(name: str, speaker: bool = False) -> OfficialLayout:
    _load_layouts()
    layout = _LAYOUTS.get((name, speaker))
    if layout is None:
        raise DataError(f"no official layout '{name}{' --speaker' if speaker else ''}'; known: "
                        f"{', '.join(known_layouts())}", field="--from")
    return layout


# ---------------------------------------------------------------------------------- reading
def read_part(path: str | os.PathLike, layout: OfficialLayout, part: str) -> dict[str, torch.Tensor]:
    """One official file -> its ``state_dict`` (tensors by official key). Loaded safely
    (``weights_only=True``): official files hold tensors, numbers and optimiser states only."""
    path = Path(path)
    if not path.is_file():
        raise DataError("no such file" if not path.exists() else "is not a file", file=str(path))
    try:
        with torch.serialization.safe_globals(list(layout.safe_globals)):
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged or foreign file
        if isinstance(exc, pickle.UnpicklingError) and "global" in str(exc).lower():
            raise DataError("holds Python objects beyond tensors and plain types (a pickled model, not a "
                            "state_dict); only safe loads are done", file=str(path)) from None
        raise DataError(f"not a readable torch file ({type(exc).__name__})", file=str(path)) from None
    state = layout.unwrap(obj, part)
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise DataError(f"expected the {part}'s state_dict (a mapping of tensors) as {layout.label} saves it",
                        file=str(path))
    return dict(state)


def check_keys(state: Mapping[str, Any], expected: frozenset[str], file: str, what: str) -> None:
    """Refuse, in one line naming the missing and the extra keys, a state of another layout."""
    missing, extra = sorted(expected - set(state)), sorted(set(state) - expected)
    if missing or extra:
        def some(keys):
            return ", ".join(keys[:4]) + (f" and {len(keys) - 4} more" if len(keys) > 4 else "")
        said = [f"missing {some(missing)}"] * bool(missing) + [f"extra {some(extra)}"] * bool(extra)
        raise DataError(f"not {what}: " + "; ".join(said), file=file)


def read_official(layout: OfficialLayout, files: Sequence[str | os.PathLike]) -> dict[str, torch.Tensor]:
    """The official files of one run (``layout.parts``, in order) -> one state, keys prefixed
    ``<part>.``; a file of another layout is refused naming its missing and extra keys."""
    if len(files) != len(layout.parts):
        raise DataError(f"--from {layout.label} reads {len(layout.parts)} file(s) ({', '.join(layout.parts)}), "
                        f"got {len(files)}", field="files")
    state: dict[str, torch.Tensor] = {}
    for part, file in zip(layout.parts, files):
        own = read_part(file, layout, part)
        check_keys(own, layout.keys[part], str(file), f"the {part} of {layout.label}")
        state.update({f"{part}.{k}": v for k, v in own.items()})
    return state


def read_vocab_file(path: str | os.PathLike) -> list[str]:
    """An official vocabulary file: one word per line, in index order."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise DataError("no such vocabulary file", file=str(path)) from None
    except UnicodeDecodeError:
        raise DataError("not UTF-8 text", file=str(path)) from None
    words = [w.strip() for w in lines if w.strip()]
    if not words:
        raise DataError("the vocabulary file is empty", file=str(path))
    return words


# ---------------------------------------------------------------------------------- converting
def to_fgr2r_state(layout: OfficialLayout, official: dict[str, torch.Tensor],
                   vocab_words: Sequence[str]) -> tuple[dict[str, torch.Tensor], VocabOrder]:
    """An official state (as :func:`read_official` returns it) and the official vocabulary's
    words (by index) -> (the fgr2r model's ``state_dict``, the vocabulary order)."""
    order = VocabOrder.of(layout.official_words(list(vocab_words)), layout.specials)
    return layout.to_fgr2r(official, order), order


def build_follower(layout: OfficialLayout, vocab: Sequence[str], feature_dim: int,
                   params: Mapping[str, Any] | None = None):
    """The fgr2r Agent (no module) an official follower converts into, under ``layout.overrides``."""
    from fgr2r.agents.base import Agent
    from fgr2r.agents.registry import build_backbone
    from fgr2r.run.config import compose

    cfg = compose([f"agent={layout.agent}", "subinstr=false", *layout.overrides])
    from omegaconf import OmegaConf

    merged = dict(OmegaConf.to_container(cfg.agent.params))
    merged.update(params or {})
    return Agent(build_backbone(layout.agent, merged, len(vocab), feature_dim, False))


def convert(layout: OfficialLayout, files: Sequence[str | os.PathLike], vocab_file: str | os.PathLike,
            output: str | os.PathLike, overrides: Sequence[str] = (), log: Callable = print) -> Path:
    """Write the fgr2r checkpoint of an official run: a follower checkpoint that
    ``python -m fgr2r.eval ckpt=OUTPUT`` evaluates, or a speaker checkpoint that the speaker's
    loaders read. ``overrides`` (``key=value``) set the rest of the config (``features=...``,
    ``data.root=...``). Nothing is written unless the whole conversion succeeds."""
    from omegaconf import OmegaConf

    from fgr2r.run.checkpoint import load_weights, save_checkpoint

    output = Path(output)
    inputs = [Path(f) for f in files] + [Path(vocab_file)]
    if output.exists() and any(output.resolve() == p.resolve() for p in inputs if p.exists()):
        raise DataError("the output is one of the inputs", file=str(output))
    official = read_official(layout, files)
    state, order = to_fgr2r_state(layout, official, read_vocab_file(vocab_file))
    provenance = {"layout": layout.label, "source": layout.source,
                  "files": [{"path": str(Path(f).resolve()), "sha256": _sha256(f)} for f in files],
                  "vocab": {"path": str(Path(vocab_file).resolve()), "sha256": _sha256(vocab_file)},
                  "overrides": list(layout.overrides) + list(overrides)}
    if layout.speaker:
        return _convert_speaker(layout, state, order, output, overrides, provenance)
    from fgr2r.run.config import compose, derive

    cfg = derive(compose([f"agent={layout.agent}", "subinstr=false", *layout.overrides, *overrides,
                          f"run_dir={output.resolve().parent}", "threads=1"]), log=lambda *a: None)
    from fgr2r.agents.base import Agent
    from fgr2r.agents.registry import build_backbone

    feature_dim = _feature_dim(state, layout)
    backbone = build_backbone(layout.agent, OmegaConf.to_container(cfg.agent.params), len(order.words),
                              feature_dim, False)
    agent = Agent(backbone)
    load_weights(agent, {f"backbone.{k}": v for k, v in state.items()}, ", ".join(map(str, files)))
    out = save_checkpoint(output, model=agent.state_dict(), config=OmegaConf.to_container(cfg),
                          vocab=list(order.words), iteration=None, converted=provenance)
    log(f"wrote {out}: {layout.label} as agent={layout.agent} subinstr=false, {len(order.words)} words, "
        f"{feature_dim}-d features")
    return out


def _feature_dim(state: dict[str, torch.Tensor], layout: OfficialLayout) -> int:
    dim = getattr(importlib.import_module(f"fgr2r.official.{layout.name}"), "feature_dim")(state, layout.speaker)
    return int(dim)


def _convert_speaker(layout, state, order, output, overrides, provenance) -> Path:
    """A speaker checkpoint (:func:`fgr2r.run.speaker_io.save_speaker`) of the official speaker's
    weights, under ``layout.overrides`` (``speaker.*`` values) and the user's ``overrides``."""
    from omegaconf import OmegaConf

    from fgr2r.data.episodes import load_r2r
    from fgr2r.models.speaker import SpeakerConfig
    from fgr2r.models.speakers import build_speaker
    from fgr2r.run.config import compose
    from fgr2r.run.speaker_io import save_speaker
    from fgr2r.text.tokenizer import Vocab
    from fgr2r.train.speaker import derive_speaker

    cfg = derive_speaker(compose([*layout.overrides, *overrides, f"run_dir={output.resolve().parent}"],
                                 config_name="speaker"), log=lambda *a: None)
    speaker = build_speaker(SpeakerConfig(**OmegaConf.to_container(cfg.speaker)),
                            Vocab(list(order.words), layout.specials), _feature_dim(state, layout))
    try:
        speaker.load_state_dict(state)
    except RuntimeError as exc:
        raise DataError(f"the converted weights do not fit the speaker ({str(exc).splitlines()[0][:200]})",
                        field="model") from None
    try:  # the scans an object-feature vocabulary is built from, as a trained speaker records them
        train_scans = sorted({e.scan for e in load_r2r(cfg.data.train_split, cfg.data.root)})
    except DataError:
        train_scans = []
    return save_speaker(output, speaker, cfg, train_scans, iteration=0, converted=provenance)


def _sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
