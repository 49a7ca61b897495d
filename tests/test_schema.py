"""The option schema (fgr2r/conf/schema.py) is the one declaration of every option: the YAML
files do not repeat its defaults, Hydra composes exactly its defaults, the tables of README.md
and docs/module.md and ``--help`` are generated from it, and code and command line refuse a bad
value with the same one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from fgr2r.conf import schema
from fgr2r.errors import DataError
from fgr2r.models.subinstr import SubInstructionConfig
from fgr2r.options import FROM_YAML, show
from fgr2r.run.config import (
    CONFIG_DIR,
    EVAL_RULES,
    TRAIN_RULES,
    check_overrides,
    compose,
)

TRAIN = schema.options(schema.TRAIN_NODES)
EVAL = schema.options(schema.EVAL_NODES)
# where each YAML file's keys land in the composed config, and the options that may sit there
SPEAKER = schema.options(schema.SPEAKER_NODES)
PLACES = {"train.yaml": ("", TRAIN), "eval.yaml": ("", EVAL), "speaker.yaml": ("", SPEAKER),
          "data/default.yaml": ("data.", TRAIN), "dataset/r2r.yaml": ("dataset.", TRAIN),
          "dataset/r4r.yaml": ("dataset.", TRAIN)}


def yaml_keys(path: Path, prefix: str = "") -> dict[str, object]:
    """Dotted key -> value of every leaf of a config file (its defaults list and hydra left out)."""
    def walk(tree, key):
        if isinstance(tree, dict) and tree:
            for k, v in tree.items():
                yield from walk(v, f"{key}.{k}" if key else k)
        else:
            yield key, tree
    tree = {k: v for k, v in (yaml.safe_load(path.read_text()) or {}).items() if k not in ("defaults", "hydra")}
    return {prefix + k: v for k, v in walk(tree, "")}


def redeclared(path: Path, prefix: str, known: dict) -> list[str]:
    """The schema options (with a default of their own) that a YAML file sets again."""
    return sorted(k for k in yaml_keys(path, prefix) if k in known and known[k].default is not FROM_YAML)


def conf_files() -> list[tuple[Path, str, dict]]:
    files = [(CONFIG_DIR / name, *place) for name, place in PLACES.items() if place]
    files += [(p, "agent.", TRAIN) for p in sorted((CONFIG_DIR / "agent").glob("*.yaml"))]
    return files


def test_every_config_file_is_placed():
    found = {str(p.relative_to(CONFIG_DIR)) for p in CONFIG_DIR.rglob("*.yaml")} - {
        str(p.relative_to(CONFIG_DIR)) for p in (CONFIG_DIR / "features").glob("*.yaml")}
    assert found == set(PLACES) | {f"agent/{p.name}" for p in (CONFIG_DIR / "agent").glob("*.yaml")}


@pytest.mark.parametrize("path, prefix, known", conf_files(), ids=lambda v: v.name if isinstance(v, Path) else "")
def test_no_config_file_declares_a_schema_option_again(path, prefix, known):
    assert redeclared(path, prefix, known) == []


def test_the_redeclaration_finder_sees_a_planted_default(tmp_path):
    planted = tmp_path / "train.yaml"
    planted.write_text((CONFIG_DIR / "train.yaml").read_text() + "seed: 2\nsubinstr_module:\n  span: adjacent\n")
    assert redeclared(planted, "", TRAIN) == ["seed", "subinstr_module.span"]


CHOOSING = {"train": [], "data": [], "dataset_r2r": ["dataset=r2r"], "dataset_r4r": ["dataset=r4r"],
            "envdrop_module": ["agent=envdrop"]}  # a config that composes each stored node


def test_every_stored_node_is_composed_by_some_choice():
    assert {n.store for n in schema.TRAIN_NODES if n.store} == set(CHOOSING)


@pytest.mark.parametrize("store", sorted(CHOOSING))
def test_hydra_composes_exactly_the_schema_defaults(store):
    from omegaconf import OmegaConf

    node = next(n for n in schema.TRAIN_NODES if n.store == store)
    cfg = compose(CHOOSING[store])
    for o in schema.options([node]).values():
        value = OmegaConf.select(cfg, o.key, default="<absent>")
        got = OmegaConf.to_container(value) if OmegaConf.is_config(value) else value
        assert (o.key, got) == (o.key, o.default)


def test_the_speaker_config_composes_the_speaker_schema_defaults():
    from omegaconf import OmegaConf

    cfg = compose([], config_name="speaker")
    got = {k: OmegaConf.select(cfg, k) for k, o in SPEAKER.items() if o.default is not FROM_YAML}
    got = {k: OmegaConf.to_container(v) if OmegaConf.is_config(v) else v for k, v in got.items()}
    assert got == {k: o.default for k, o in SPEAKER.items() if o.default is not FROM_YAML}
    assert all(SPEAKER[k].check.test(v) for k, v in yaml_keys(CONFIG_DIR / "speaker.yaml").items() if k in SPEAKER)


def test_the_eval_config_composes_the_eval_schema_defaults():
    from omegaconf import OmegaConf

    cfg = compose(["ckpt=x.pt"], config_name="eval")
    got = {k: OmegaConf.select(cfg, k) for k in EVAL if k != "ckpt"}
    got = {k: OmegaConf.to_container(v) if OmegaConf.is_config(v) else v for k, v in got.items()}
    assert got == {k: o.default for k, o in EVAL.items() if k != "ckpt"}
    assert set(EVAL_RULES) == set(EVAL)


def test_each_agent_s_own_values_pass_the_schema_checks():
    for path in sorted((CONFIG_DIR / "agent").glob("*.yaml")):
        for key, value in yaml_keys(path, "agent.").items():
            if key in TRAIN_RULES:
                assert TRAIN_RULES[key].test(value), (path.name, key, value)


def test_a_key_two_nodes_share_must_be_declared_alike():
    from dataclasses import dataclass

    from fgr2r.options import NAME, option

    @dataclass(frozen=True)
    class Other:
        name: str = option("r9r", "another help", NAME)

    with pytest.raises(TypeError, match="dataset.name is declared twice"):
        schema.options([*schema.TRAIN_NODES, schema.Node(Other, "dataset.", None)])


# ----------------------------------------------------------------------------- one check
def test_code_and_command_line_refuse_a_module_option_with_the_same_line(capsys):
    with pytest.raises(DataError) as raised:
        SubInstructionConfig(span="all")
    assert check_overrides(["subinstr_module.span=all"], "train", TRAIN_RULES) == 2
    line = "field 'subinstr_module.span': got all; expected one of current, current_eos, current_next, adjacent"
    assert (str(raised.value), capsys.readouterr().err.strip()) == (line, f"error: {line}")


def test_the_envdrop_options_are_refused_on_the_command_line_and_in_the_recipe(capsys):
    from fgr2r.train.recipes import imitation_pass_weights

    assert check_overrides(["agent=envdrop", "agent.a2c_pointer=oracle"], "train", TRAIN_RULES) == 2
    assert capsys.readouterr().err.strip() == \
        "error: field 'agent.a2c_pointer': got oracle; expected one of predicted, teacher"
    with pytest.raises(DataError, match="^field 'agent.shift_weight': got half; expected one of separate, imitation$"):
        imitation_pass_weights({}, 0.2, "half")


# ------------------------------------------------------------------------ generated text
@pytest.mark.parametrize("path", sorted(schema.generated_tables()), ids=lambda p: p.name)
def test_the_committed_option_table_is_the_generated_one(path):
    text = path.read_text()
    first, end = schema.committed_table(text, path.name)
    assert text.split("\n")[first:end] == schema.generated_tables()[path], \
        f"regenerate with: python -m fgr2r.conf.schema --write ({path.name})"


def test_a_changed_default_changes_the_generated_table():
    rows = schema.option_table(["subinstr_module.threshold"])
    assert rows == [("| `subinstr_module.threshold` | `0.5` | a finite number >= 0 | shift when p_shift > threshold "
                     "(evaluation); above 1 the pointer never moves (a control) |")]
    drifted = schema.with_table(f"x\n{schema.MARKER}\n| a |\n\ny", ["| b |"])
    assert drifted == f"x\n{schema.MARKER}\n| b |\n\ny"


def test_the_readme_table_names_every_module_option():
    readme = (schema.REPO / "README.md").read_text()
    wanted = ["subinstr", *(f"subinstr_module.{k}" for k in SubInstructionConfig.__dataclass_fields__),
              "agent.shift_weight", "agent.a2c_pointer"]
    assert [k for k in wanted if f"| `{k}` |" not in readme] == []


def test_train_help_prints_every_schema_option_with_its_default_and_range():
    done = subprocess.run([sys.executable, "-m", "fgr2r.train", "agent=envdrop", "--help"], capture_output=True,
                          text=True, timeout=120, check=False)
    lines = [line.strip() for line in done.stdout.splitlines()]
    missing = [k for k, o in TRAIN.items() if o.default is not FROM_YAML and k != "dataset.name" and not any(
        line.startswith(f"{k}={show(o.default)} ") and line.endswith(f"({o.check.expected})") for line in lines)]
    choices = [line.split()[0] for line in lines if line.startswith("dataset=")]  # dataset.name: the group's choice
    assert (done.returncode, missing, choices) == (0, [], ["dataset=r2r", "dataset=r4r"])


def test_the_pragmatic_schema_has_the_defaults_of_the_pragmatic_search():
    """PragmaticConfig (the search's own options, checked in code) keeps its defaults beside the
    schema's ``pragmatic.*``; the two must not drift apart."""
    from dataclasses import fields

    from fgr2r.eval.pragmatic.config import PragmaticConfig

    ours = {f.name: f.default for f in fields(PragmaticConfig)}
    assert {k: EVAL[f"pragmatic.{k}"].default for k in ours} == ours
