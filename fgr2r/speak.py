"""Speaker command line: ``python -m fgr2r.speak <command> ...``.

Commands:

- ``sample-paths -o PATHS.json``: augmentation paths in the R2R train scans (shortest paths of
  4-7 viewpoints and 5-20 m, none of the validation or test routes; :mod:`fgr2r.data.sample_paths`);
- ``train [key=value ...]``: train the speaker; the overrides are Hydra's, over
  ``fgr2r/conf/speaker.yaml`` (e.g. ``features=random iterations=1000 speaker.dropout=0.5``);
- ``generate --speaker CKPT --paths PATHS.json -o OUT.json``: one greedy instruction per path,
  written in R2R's format (``instructions: [text]``) so that
  ``fgr2r.data.episodes.load_r2r(split, file=OUT.json)`` reads it;
- ``bleu --speaker CKPT --split val_unseen``: corpus BLEU-4 of the greedy instructions against
  the split's human ones.

Bad input (a missing or malformed file, an unknown scan or viewpoint, a corrupt checkpoint, an
invalid override) is one line on stderr naming the file and field, exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from fgr2r.atomic import checked_target, write_text
from fgr2r.errors import ArgumentParser, count, number, run_command
from fgr2r.paths import file_sha256


def _run_sample_paths(args: argparse.Namespace) -> int:
    from fgr2r.data.sample_paths import PathShape, sample_paths, write_paths
    from fgr2r.paths import data_root

    checked_target(args.out)  # a bad -o fails now, not after the sampling
    shape = PathShape(args.min_viewpoints, args.max_viewpoints, args.min_distance, args.max_distance)
    items = sample_paths(data_root(args.data_root), args.num_paths, seed=args.seed, shape=shape,
                         first_path_id=args.first_path_id)
    out = write_paths(items, args.out)
    print(f"wrote {out}: {len(items)} paths in {len({i['scan'] for i in items})} scans")
    return 0


def _add_sample_paths(sub) -> None:
    p = sub.add_parser("sample-paths", help="sample augmentation paths in the train scans",
                       description="Shortest paths between viewpoint pairs of the R2R train scans with R2R's "
                                   "length statistics; validation/test routes are left out. Deterministic "
                                   "from --seed.")
    p.add_argument("-o", "--out", required=True, help="output JSON (R2R format without instructions)")
    p.add_argument("--data-root", default=None, help="data root (default: $FGR2R_DATA or ./data)")
    p.add_argument("--num-paths", type=count(1), default=None, help="how many (default: every eligible pair)")
    p.add_argument("--seed", type=count(0), default=0)
    p.add_argument("--min-viewpoints", type=count(2), default=4)
    p.add_argument("--max-viewpoints", type=count(2), default=7)
    p.add_argument("--min-distance", type=number(minimum=0), default=5.0, help="[m]")
    p.add_argument("--max-distance", type=number(minimum=0), default=20.0, help="[m]")
    p.add_argument("--first-path-id", type=count(0), default=1_000_000, help="path_id of the first path")
    p.set_defaults(run=_run_sample_paths)


def _run_train(args: argparse.Namespace) -> int:
    from fgr2r.paths import shown_path
    from fgr2r.run.config import compose
    from fgr2r.train.speaker import train_speaker

    summary = train_speaker(compose(args.overrides, config_name="speaker"), overrides=args.overrides)
    print(json.dumps(summary, indent=2))
    run = Path(summary["run_dir"])
    print(f"run folder: {shown_path(run)}")
    for ckpt in sorted((run / "checkpoints").glob("*.pt")):
        print(f"checkpoint: {shown_path(ckpt)}")
    return 0


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train the speaker (Hydra overrides key=value)",
                       description="Train the speaker with teacher forcing; key=value overrides over "
                                   "fgr2r/conf/speaker.yaml.")
    p.add_argument("overrides", nargs="*", help="e.g. features=random iterations=1000 run_dir=runs/spk")
    p.set_defaults(run=_run_train)


def _load(args):
    from fgr2r.run.speaker_io import load_speaker, speaker_world

    loaded = load_speaker(args.speaker, "cpu")
    cfg, graph, env, features = speaker_world(loaded, args.data_root, args.device, log=lambda *a: None)
    return loaded, cfg, graph, env, features


def _run_generate(args: argparse.Namespace) -> int:
    from fgr2r.data.sample_paths import read_paths, write_paths
    from fgr2r.run.speaker_io import SpeakerPath, generate_for

    checked_target(args.out, [args.paths, args.speaker])  # a bad -o (or an input) fails now, not after the decoding

    loaded, _, graph, env, features = _load(args)
    items = read_paths(args.paths, graph)
    paths = [SpeakerPath(p.path_id, p.scan, p.path, p.heading) for p in items]
    words = generate_for(loaded.speaker, env, features, paths, args.batch_size, progress=args.progress)
    out = []
    for p, w in zip(items, words):
        item = {k: v for k, v in p.item.items() if k not in ("instructions", "new_instructions", "chunk_view")}
        out.append({**item, "instructions": [" ".join(w)]})
    write_paths(out, args.out, inputs=[args.paths, args.speaker])
    side = write_provenance(args.out, {
        "command": "python -m fgr2r.speak generate",
        "speaker": {"checkpoint": str(Path(args.speaker).resolve()), "sha256": file_sha256(args.speaker),
                    "iteration": loaded.iteration},
        "decoding": f"greedy (argmax), UNK never emitted, at most {loaded.speaker.cfg.max_decode} words",
        "paths": {"file": str(Path(args.paths).resolve()), "sha256": file_sha256(args.paths)},
        "instructions": len(out)})
    print(f"wrote {args.out}: {len(out)} instructions (provenance in {side})")
    return 0


def write_provenance(data_file, record: dict) -> Path:
    """``<data_file>.provenance.json`` beside a generated file (which keeps the plain R2R schema):
    what wrote it, from which inputs (with sha256), when, and the library's git commit."""
    import datetime

    from fgr2r.run.info import git_sha

    side = Path(f"{data_file}.provenance.json")
    write_text(side, json.dumps({**record, "created": datetime.datetime.now(datetime.timezone.utc).isoformat(),
                                 "fgr2r_git_sha": git_sha()}, indent=2) + "\n")
    return side


def _add_common(p) -> None:
    p.add_argument("--speaker", required=True, help="speaker checkpoint (last.pt or best_val_unseen_bleu.pt)")
    p.add_argument("--data-root", default=None, help="data root (default: the training run's)")
    p.add_argument("--device", default="auto", help="auto (cuda when available) | cpu | cuda | cuda:N")
    p.add_argument("--batch-size", type=count(1), default=64, help="paths decoded at once")
    p.add_argument("--progress", action="store_true", help="a progress bar")


def _add_generate(sub) -> None:
    p = sub.add_parser("generate", help="write one instruction per path (R2R format)")
    _add_common(p)
    p.add_argument("--paths", required=True, help="R2R-format paths (e.g. from sample-paths)")
    p.add_argument("-o", "--out", required=True, help="output JSON")
    p.set_defaults(run=_run_generate)


def _run_bleu(args: argparse.Namespace) -> int:
    from fgr2r.run.speaker_io import speaker_bleu, split_paths

    loaded, cfg, graph, env, features = _load(args)
    paths = split_paths(args.split, cfg.data.root, graph, args.max_paths)
    bleu, _ = speaker_bleu(loaded.speaker, env, features, paths, args.batch_size, progress=args.progress)
    print(f"{args.split}: BLEU-4 {bleu:.4f} over {len(paths)} paths (iteration {loaded.iteration})")
    return 0


def _add_bleu(sub) -> None:
    p = sub.add_parser("bleu", help="BLEU-4 of the greedy instructions on a split")
    _add_common(p)
    p.add_argument("--split", default="val_unseen", help="an R2R split with paths (train, val_seen, val_unseen)")
    p.add_argument("--max-paths", type=count(1), default=None, help="only the first N paths")
    p.set_defaults(run=_run_bleu)


_COMMANDS = (_add_sample_paths, _add_train, _add_generate, _add_bleu)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="python -m fgr2r.speak", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for add in _COMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the command, return the exit code."""
    args = build_parser().parse_args(argv)
    return run_command(lambda: args.run(args), ValueError)


if __name__ == "__main__":
    sys.exit(main())
