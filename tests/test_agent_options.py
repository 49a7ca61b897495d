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


# a value each kind of check refuses, by what the check accepts in words
REFUSED = {"an integer >= 1": "0", "a number in [0, 1)": "1", "true or false": "yes", "a finite number >= 0": "-1",
           "a finite number below 1 (the progress target's top), or null": "1.5", "a non-empty path, or null": "''",
           "an even integer >= 2 (a bidirectional encoder: hidden / 2 a direction)": "511"}


def _params_cases():
    for agent, node in schema.BACKBONE_NODES.items():
        for o in schema.options([node]).values():
            bad = "bogus" if o.check.expected.startswith("one of ") else REFUSED[o.check.expected]
            yield agent, o.key, bad, o.check.expected


@pytest.mark.parametrize("agent, key, bad, expected", list(_params_cases()))
def test_a_bad_value_of_each_backbone_s_params_is_one_line(agent, key, bad, expected, capsys):
    # the backbone's dataclass is the schema of agent.params: its checks, for its agent only
    assert check_overrides([f"agent={agent}", f"{key}={bad}"], "train", TRAIN_RULES) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: field '{key}': got ") and err[0].endswith(f"expected {expected}")


def test_a_params_check_is_the_agent_s_own():
    # 511 is a fine LSTM size for Self-Monitoring, not for EnvDrop's bidirectional encoder
    check_config(compose(["agent=selfmonitor", "agent.params.hidden=511"]), TRAIN_RULES)
    with pytest.raises(Exception, match="field 'agent.params.hidden': got 511; expected an even integer"):
        check_config(compose(["agent=envdrop", "agent.params.hidden=511"]), TRAIN_RULES)


def test_a_backbone_config_built_in_code_checks_its_values():
    from fgr2r.agents.selfmonitor import SelfMonitorConfig
    from fgr2r.errors import DataError

    with pytest.raises(DataError, match="field 'agent.params.bn_statistics': got grid; expected one of padded, real"):
        SelfMonitorConfig(bn_statistics="grid")
