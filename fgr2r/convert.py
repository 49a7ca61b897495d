"""Convert an official checkpoint into an fgr2r checkpoint.

``python -m fgr2r.convert --from seq2seq|speaker_follower|selfmonitor|envdrop [--speaker]
FILE [FILE] --vocab VOCAB.txt -o CKPT [key=value ...]``

The files are those the official run saved (Seq2Seq and Speaker-Follower: the encoder's then the
decoder's; Self-Monitoring and EnvDrop: the one file), ``--vocab`` the official vocabulary file
the run was trained with (one word per line). The output evaluates with ``python -m fgr2r.eval
ckpt=CKPT`` (a follower) or loads as a speaker; ``key=value`` arguments set the rest of its
config (``features=resnet152``, ``data.root=...``). A file of another layout is refused in one
line naming its missing and extra keys."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from fgr2r.atomic import check_not_input
from fgr2r.errors import ArgumentParser, run_command
from fgr2r.official import convert, get_layout, known_layouts


def main(argv: Sequence[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m fgr2r.convert", description=__doc__.split("\n\n")[0])
    parser.add_argument("--from", dest="layout", required=True,
                        choices=sorted({name.split()[0] for name in known_layouts()}),
                        help="the official code that saved the files")
    parser.add_argument("--speaker", action="store_true", help="the files are that code's speaker, not its follower")
    parser.add_argument("files", nargs="+", help="the official checkpoint file(s), in the order the layout names")
    parser.add_argument("--vocab", required=True, help="the official vocabulary file the run was trained with")
    parser.add_argument("-o", "--output", required=True, help="the fgr2r checkpoint to write")
    args, overrides = parser.parse_known_args(argv)
    bad = [o for o in overrides if "=" not in o or o.startswith("-")]
    if bad:
        parser.error(f"unrecognized arguments: {' '.join(bad)} (config values are key=value)")

    def run() -> None:
        check_not_input(args.output, [*args.files, args.vocab])  # never over an official file it reads
        convert(get_layout(args.layout, args.speaker), args.files, args.vocab, args.output, overrides)

    return run_command(run)


if __name__ == "__main__":
    sys.exit(main())
