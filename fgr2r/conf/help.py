"""``--help`` of the Hydra commands: the option table generated from the schema
(:mod:`fgr2r.conf.schema`: ``key=default  help (accepted values)``), each agent's own values (the
comments of its YAML file, with the schema's range where it has one) and the README's example
commands, instead of Hydra's banner.

:func:`documented_options` turns a YAML file into ``key=value  comment`` lines, nested keys
dotted, a comment's continuation lines joined. Hydra's own help stays under ``--hydra-help``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

from fgr2r.conf import schema

CONF = Path(__file__).resolve().parent
_KEY = re.compile(r"^(?P<indent> *)(?P<key>[A-Za-z_][\w.-]*):(?P<value>[^#]*?)\s*(?:#\s?(?P<comment>.*))?$")
_MORE = re.compile(r"^ +#\s?(?P<comment>.*)$")  # an indented comment line: the previous key's, continued

TRAIN_EXAMPLES = (
    "python -m fgr2r.train agent=selfmonitor subinstr=true",
    "python -m fgr2r.train agent=seq2seq|selfmonitor|speaker_follower|envdrop subinstr=true|false "
    "features=objects|resnet152|random seed=1",
    "python -m fgr2r.train -m seed=1,2,3 subinstr=false,true            # a sweep",
    "python -m fgr2r.train agent=selfmonitor subinstr=true resume=true  # continue a killed run exactly",
    "torchrun --nproc_per_node=2 -m fgr2r.train agent=selfmonitor       # DistributedDataParallel",
)
EVAL_EXAMPLES = (
    "python -m fgr2r.eval ckpt=RUN_DIR/checkpoints/best_val_unseen_sr.pt split=val_unseen",
    "python -m fgr2r.eval ckpt=... oracle_shift=true                     # the policy with perfect shifting (diagnostic)",
    "python -m fgr2r.eval ckpt=... shift_threshold=0.7                   # another p_shift threshold",
    "python -m fgr2r.eval ckpt=... threshold_sweep=[0.3,0.4,0.5,0.6,0.7]  # the threshold with the best val_seen SR",
    "python -m fgr2r.eval ckpt=FOLLOWER_CKPT split=val_unseen pragmatic.speaker=SPEAKER_CKPT pragmatic.beam=40 "
    "pragmatic.weight=0.95",
)


def wants_help(argv: Sequence[str]) -> bool:
    return "--help" in argv or "-h" in argv


def documented_options(path: Path, prefix: str = "", skip: Sequence[str] = ("defaults", "hydra"),
                       accepted: Mapping[str, str] | None = None) -> list[str]:
    """``prefix + key=value  comment`` for every key of the YAML file at ``path`` (sections give
    their keys a dotted prefix; the top-level keys in ``skip`` and their contents are left out);
    ``(what is accepted)`` after the comment of a key in ``accepted``."""
    entries: list[list[str]] = []  # [option, comment, dotted key] of each line
    stack: list[tuple[int, str]] = []  # (indent, section name) of the open sections
    skipping: int | None = None  # indent of a skipped section
    for raw in path.read_text().splitlines():
        more = _MORE.match(raw)
        if more and entries and skipping is None:
            entries[-1][1] += f" {more['comment'].strip()}"
            continue
        m = _KEY.match(raw)
        if not m:
            continue
        indent, key, value = len(m["indent"]), m["key"], m["value"].strip()
        if skipping is not None and indent > skipping:
            continue
        skipping = None
        while stack and stack[-1][0] >= indent:
            stack.pop()
        if indent == 0 and key in skip:
            skipping = indent
            continue
        name = prefix + ".".join([s for _, s in stack] + [key])
        if not value:  # a section
            stack.append((indent, key))
            if m["comment"]:
                entries.append([f"{name}.*", m["comment"], ""])
            continue
        entries.append([f"{name}={value}", m["comment"] or "", name])
    accepted = accepted or {}
    return [_option(option, f"{comment} ({accepted[name]})".strip() if name in accepted else comment)
            for option, comment, name in entries]


def _option(option: str, comment: str | None, width: int = 34) -> str:
    if not comment:
        return option
    return f"{option:<{width}} {comment.strip()}" if len(option) < width else f"{option}  {comment.strip()}"


def file_comment(path: Path) -> str:
    """The first comment line of a config file (what the file is)."""
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
    return ""


def _choice(argv: Sequence[str], group: str, default: str) -> str:
    for arg in argv:
        if arg.startswith(f"{group}="):
            return arg.split("=", 1)[1]
    return default


def _group(group: str) -> str:
    names = sorted(p.stem for p in (CONF / group).glob("*.yaml"))
    return "\n".join(f"  {group}={name:<18} {file_comment(CONF / group / f'{name}.yaml')}" for name in names)


def _indent(lines: Sequence[str]) -> str:
    return "\n".join(f"  {line}" for line in lines)


def _schema_lines(node: schema.Node) -> str:
    return _indent([schema.help_line(o) for o in schema.options([node]).values()])


def _node(store: str) -> schema.Node:
    return next(n for n in (*schema.TRAIN_NODES, *schema.EVAL_NODES, *schema.BACKBONE_NODES.values())
                if n.store == store)


def _agent_nodes(agent_file: Path) -> list[schema.Node]:
    """The schema nodes an agent's file names in its defaults list (``/schema/NAME@_here_``, and
    its backbone's ``/schema/params_NAME@params``)."""
    return [_node(m) for m in re.findall(r"^\s*- /schema/(\w+)@(?:_here_|params)\b", agent_file.read_text(),
                                         flags=re.MULTILINE)]


def train_help(argv: Sequence[str] = ()) -> str:
    """``python -m fgr2r.train --help`` (``agent=NAME --help``: that agent's options)."""
    agent = _choice(argv, "agent", "selfmonitor")
    agent_file = CONF / "agent" / f"{agent}.yaml"
    if not agent_file.is_file():
        agent, agent_file = "selfmonitor", CONF / "agent" / "selfmonitor.yaml"
    accepted = {k: c.expected for k, c in schema.rules(schema.TRAIN_NODES).items()}
    agent_lines = documented_options(agent_file, "agent.", accepted=accepted)
    agent_lines += [schema.help_line(o) for n in _agent_nodes(agent_file) for o in schema.options([n]).values()]
    return _page(
        "usage: python -m fgr2r.train [KEY=VALUE ...]    (Hydra overrides; -m KEY=A,B,... for a sweep)",
        "Trains a follower (with or without the sub-instruction module), evaluates it every eval_every\n"
        "iterations, keeps the best and the last checkpoint, and ends by printing the run folder and\n"
        "the checkpoints' paths. Without the R2R data it trains on the synthetic world.",
        TRAIN_EXAMPLES,
        [("options (fgr2r.conf.schema.TrainOptions; key=default  what (accepted values)):", _schema_lines(_node("train"))),
         ("data (fgr2r.conf.schema.DataOptions):", _schema_lines(_node("data"))),
         ("datasets (dataset=NAME):", _group("dataset")),
         ("options of dataset=r4r (fgr2r.conf.schema.R4ROptions):",
          _indent([schema.help_line(o) for o in schema.options([_node("dataset_r4r")]).values()
                   if o.key != "dataset.name"])),
         ("agents (agent=NAME; each key of the agent's file is agent.KEY=...):", _group("agent")),
         ("features:", _group("features")),
         (f"options of agent={agent} (fgr2r/conf/agent/{agent}.yaml; `agent=NAME --help` shows another's):",
          _indent(agent_lines))])


def eval_help() -> str:
    """``python -m fgr2r.eval --help``."""
    return _page(
        "usage: python -m fgr2r.eval ckpt=PATH [KEY=VALUE ...]    (Hydra overrides)",
        "Evaluates a checkpoint written by training and writes, per split, trajectories_<split>.json\n"
        "(leaderboard format), metrics_<split>.json and steps_<split>.json; prints the metrics and\n"
        "then the folder it wrote. RUN_DIR is the run folder training printed.",
        EVAL_EXAMPLES,
        [("options (fgr2r.conf.schema.EvalOptions; key=default  what (accepted values)):",
          _schema_lines(_node("eval")))])


def _page(usage: str, about: str, examples: Sequence[str], sections: Sequence[tuple[str, str]]) -> str:
    """A help page: usage, what the command does, examples, then each (heading, body) section."""
    parts = [usage, "", about, "", "examples:", _indent(examples), ""]
    for heading, body in sections:
        parts += [heading, body, ""]
    return "\n".join([*parts, "Hydra's own options: --hydra-help"])
