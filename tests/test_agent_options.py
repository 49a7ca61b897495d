"""``agent.recipe``, EnvDrop's ``agent.a2c.*`` and ``agent.bt.*``, and ``features.*`` are checked
for type and range from the schema (fgr2r.conf.schema) before a run starts: a bad value is one
line naming the key, the value and what is accepted."""

import pytest

from fgr2r.conf import schema
from fgr2r.run.config import TRAIN_RULES, check_config, check_overrides, compose

# one bad value of each option, the group that has it, and the line the command prints for it
LINES = {
    "agent.recipe=reinforce": ("agent=selfmonitor", "got reinforce; expected one of imitation, il_a2c, bt_envdrop"),
    "agent.a2c.gamma=1.5": ("agent=envdrop", "got 1.5; expected a number in [0, 1]"),
    "agent.a2c.entropy_weight=-0.1": ("agent=envdrop", "got -0.1; expected a finite number >= 0"),
    "agent.a2c.value_weight=half": ("agent=envdrop", "got half; expected a finite number >= 0"),
    "agent.a2c.success_reward=-2": ("agent=envdrop", "got -2; expected a finite number >= 0"),
    "agent.a2c.success_distance=0": ("agent=envdrop", "got 0; expected a finite number > 0"),
    "agent.bt.speaker=''": ("agent=envdrop", "got ''; expected a non-empty path, or null"),
    "agent.bt.paths=''": ("agent=envdrop", "got ''; expected a non-empty path, or null"),
    "agent.bt.listener=''": ("agent=envdrop", "got ''; expected a non-empty path, or null"),
    "agent.bt.augmented_weight=-1": ("agent=envdrop", "got -1; expected a finite number >= 0"),
    "agent.bt.env_dropout=1": ("agent=envdrop", "got 1; expected a number in [0, 1)"),
    "agent.bt.parser=nltk": ("agent=envdrop", "got nltk; expected one of spacy, stanza, conllu"),
    "features.kind=clip": ("features=objects", "got clip; expected one of objects, store, random"),
    "features.path=''": ("features=objects", "got ''; expected a non-empty path, or null"),
    "features.min_count=0": ("features=objects", "got 0; expected an integer >= 1"),
    "features.num_buckets=2.5": ("features=objects", "got 2.5; expected an integer >= 1"),
    "features.dim=-3": ("features=random", "got -3; expected an integer >= 1"),
    "features.seed=-1": ("features=random", "got -1; expected an integer >= 0"),
}
PREFIXES = ("agent.recipe", "agent.a2c.", "agent.bt.", "features.")


def test_each_such_option_of_the_schema_has_a_bad_value_here():
    keys = {k for k in schema.options(schema.TRAIN_NODES) if k.startswith(PREFIXES)}
    assert {o.split("=")[0] for o in LINES} == keys


@pytest.mark.parametrize("override", sorted(LINES))
def test_a_bad_value_is_one_line_on_the_command_line(override, capsys):
    group, line = LINES[override]
    assert check_overrides([group, override], "train", TRAIN_RULES) == 2
    assert capsys.readouterr().err.splitlines() == [f"error: field '{override.split('=')[0]}': {line}"]


@pytest.mark.parametrize("groups", [["agent=selfmonitor"], ["agent=seq2seq"], ["agent=speaker_follower"],
                                    ["agent=envdrop"], ["agent=envdrop", "agent.recipe=bt_envdrop"],
                                    ["features=random"], ["features=resnet152"]])
def test_every_shipped_value_passes(groups):
    check_config(compose(groups), TRAIN_RULES)


def test_the_names_the_schema_accepts_are_those_the_library_has():
    from fgr2r.text.parsers import BACKENDS
    from fgr2r.train.recipes import RECIPES

    assert set(schema.RECIPES) == set(RECIPES) and set(schema.PARSERS) == set(BACKENDS)
