"""Every ``dataset.*`` option (and the backbone's sizes) is checked for type and range before a
run starts, from the schema (fgr2r.conf.schema.R4ROptions): a bad value is one line naming the
key, the value and what is accepted, never a traceback or a run that trains."""

import pytest

from fgr2r.conf import schema
from fgr2r.errors import DataError
from fgr2r.run.config import TRAIN_RULES, check_config, check_overrides, compose

BAD = [("dataset.eval_subset=-5", "dataset.eval_subset"), ("dataset.eval_subset=abc", "dataset.eval_subset"),
       ("dataset.eval_subset=0", "dataset.eval_subset"), ("dataset.max_steps=0", "dataset.max_steps"),
       ("dataset.max_steps=2.5", "dataset.max_steps"), ("dataset.distance_threshold=-1", "dataset.distance_threshold"),
       ("dataset.distance_threshold=far", "dataset.distance_threshold"), ("dataset.max_length=0", "dataset.max_length"),
       ("dataset.progress_floor=2", "dataset.progress_floor"), ("dataset.rule=mine", "dataset.rule"),
       ("dataset.final_full_eval=maybe", "dataset.final_full_eval"), ("dataset.eval_subset_seed=-1", "dataset.eval_subset_seed"),
       ("agent.params.max_steps=0", "agent.params.max_steps"), ("agent.params.dropout=1.5", "agent.params.dropout"),
       ("agent.feedback=guess", "agent.feedback")]


@pytest.mark.parametrize("override, key", BAD)
def test_a_bad_dataset_or_agent_option_is_refused_naming_the_key(override, key):
    with pytest.raises(DataError, match=f"^field '{key.replace('.', '[.]')}': got "):
        check_config(compose(["dataset=r4r", override]), TRAIN_RULES)


def test_the_command_line_refuses_it_in_one_line(capsys):
    assert check_overrides(["dataset=r4r", "dataset.eval_subset=-5"], "train", TRAIN_RULES) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: field 'dataset.eval_subset': got -5; expected an integer >= 1, or null"


# one bad value of each dataset.* option, and the whole line the command prints for it
LINES = {
    "dataset.name=r5r": "got r5r; expected one of r2r, r4r",
    "dataset.rule=mine": "got mine; expected one of paper, proposed",
    "dataset.speaker=''": "got ''; expected a non-empty path, or null",
    "dataset.distance_threshold=-1": "got -1; expected a finite number >= 0",
    "dataset.max_length=2.5": "got 2.5; expected an integer >= 1",
    "dataset.max_steps=0": "got 0; expected an integer >= 1, or null",
    "dataset.progress_floor=1": "got 1; expected a finite number below 1 (the progress target's top), or null",
    "dataset.eval_subset=abc": "got abc; expected an integer >= 1, or null",
    "dataset.eval_subset_seed=-1": "got -1; expected an integer >= 0",
    "dataset.final_full_eval=maybe": "got maybe; expected true or false",
}


def test_each_dataset_option_of_the_schema_has_a_bad_value_here():
    keys = {k for k in schema.options(schema.TRAIN_NODES) if k.startswith("dataset.")}
    assert {o.split("=")[0] for o in LINES} == keys


@pytest.mark.parametrize("override", sorted(LINES))
def test_a_bad_value_of_each_dataset_option_is_one_line_on_the_command_line(override, capsys):
    assert check_overrides(["dataset=r4r", override], "train", TRAIN_RULES) == 2
    key = override.split("=")[0]
    assert capsys.readouterr().err.splitlines() == [f"error: field '{key}': {LINES[override]}"]


@pytest.mark.parametrize("override", ["dataset.eval_subset=null", "dataset.eval_subset=10", "dataset.max_steps=null",
                                      "dataset.max_steps=20", "dataset.distance_threshold=0", "dataset.progress_floor=null",
                                      "dataset.progress_floor=-1.0", "dataset.rule=proposed"])
def test_the_documented_values_pass(override):
    check_config(compose(["dataset=r4r", override]), TRAIN_RULES)
    check_config(compose([]), TRAIN_RULES)  # R2R's group has only its name
