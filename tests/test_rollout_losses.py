"""Short seeded runs of every backbone, with and without the sub-instruction module and with each
of its options, give the committed table of losses, metrics and per-step record digests to the
last digit (tests/rollout_cases.py says what each row holds and how to regenerate the table)."""

import json

import pytest
from rollout_cases import CASES, FIXTURE, compute_table


def _differences(expected, got, path=""):
    """The paths (``case/updates/1/action``) where two nested tables differ."""
    if isinstance(expected, dict) and isinstance(got, dict):
        out = [f"{path}/{k}: missing" for k in expected.keys() - got.keys()]
        out += [f"{path}/{k}: not in the fixture" for k in got.keys() - expected.keys()]
        for k in expected.keys() & got.keys():
            out += _differences(expected[k], got[k], f"{path}/{k}")
        return out
    if isinstance(expected, list) and isinstance(got, list) and len(expected) == len(got):
        return [d for i, (e, g) in enumerate(zip(expected, got)) for d in _differences(e, g, f"{path}/{i}")]
    return [] if expected == got else [f"{path}: {expected!r} -> {got!r}"]


@pytest.mark.realdata
def test_the_fixture_covers_every_case():
    assert sorted(json.loads(FIXTURE.read_text())) == sorted(case.name for case in CASES)


@pytest.mark.realdata
def test_losses_metrics_and_records_equal_the_committed_table(real_root, tmp_path):
    expected = json.loads(FIXTURE.read_text())
    got = json.loads(json.dumps(compute_table(real_root, tmp_path)))  # the fixture's own rounding: none
    differences = sorted(_differences(expected, got))
    assert not differences, f"{len(differences)} values changed:\n" + "\n".join(differences[:40])
