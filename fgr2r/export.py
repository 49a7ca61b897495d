"""``python -m fgr2r.export CKPT -o MODEL.pt``: the weights-plus-config bundle of a follower or
speaker checkpoint, to release or share (no optimiser or sampler state: about a third of the
size). ``python -m fgr2r.eval ckpt=MODEL.pt`` and the speaker's loaders read it as they read the
checkpoint; it records the source, the iteration, the selection it won and the run's evaluation."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from fgr2r.errors import ArgumentParser, run_command
from fgr2r.run.checkpoint import export_checkpoint


def main(argv: Sequence[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.export", description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", help="a checkpoint written by training (e.g. checkpoints/best_val_unseen_sr.pt)")
    parser.add_argument("-o", "--output", required=True, help="where to write the exported model")
    args = parser.parse_args(argv)

    def run() -> None:
        out = export_checkpoint(args.checkpoint, args.output)
        print(f"wrote {out} ({out.stat().st_size / 2**20:.1f} MiB)")

    return run_command(run)


if __name__ == "__main__":
    sys.exit(main())
