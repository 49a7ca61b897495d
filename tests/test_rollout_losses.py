"""Short seeded runs of every backbone, with and without the sub-instruction module and with each
of its options, give the committed table of losses, metrics and per-step record digests: every discrete value
exactly, every float to a relative 1e-4 (tests/rollout_cases.py says what each row holds, why floats
get a tolerance, and how to regenerate the table)."""

import json
import math

import pytest
from rollout_cases import CASES, FIXTURE, compute_table


# A float's last bits depend on the CPU (up to 2e-5 relative between AVX-512 and AVX2 kernels after
# three updates); a change of wiring moves a loss by far more than this.
RELATIVE = 1e-4
ABSOLUTE = 1e-7


def _differences(expected, got, path=""):
    """The paths (``case/updates/1/action``) where two nested tables differ: floats within
    :data:`RELATIVE` (or :data:`ABSOLUTE` near zero) count as equal, everything else must be equal."""
    if isinstance(expected, dict) and isinstance(got, dict):
        out = [f"{path}/{k}: missing" for k in expected.keys() - got.keys()]
        out += [f"{path}/{k}: not in the fixture" for k in got.keys() - expected.keys()]
        for k in expected.keys() & got.keys():
            out += _differences(expected[k], got[k], f"{path}/{k}")
        return out
    if isinstance(expected, list) and isinstance(got, list) and len(expected) == len(got):
        return [d for i, (e, g) in enumerate(zip(expected, got)) for d in _differences(e, g, f"{path}/{i}")]
    if isinstance(expected, float) and isinstance(got, float):
        same = math.isclose(expected, got, rel_tol=RELATIVE, abs_tol=ABSOLUTE)
    else:
        same = type(expected) is type(got) and expected == got
    return [] if same else [f"{path}: {expected!r} -> {got!r}"]


@pytest.mark.realdata
def test_the_fixture_covers_every_case():
    assert sorted(json.loads(FIXTURE.read_text())) == sorted(case.name for case in CASES)


@pytest.mark.realdata
def test_losses_metrics_and_records_equal_the_committed_table(real_root, tmp_path):
    expected = json.loads(FIXTURE.read_text())
    got = json.loads(json.dumps(compute_table(real_root, tmp_path)))  # the fixture's own rounding: none
    differences = sorted(_differences(expected, got))
    assert not differences, f"{len(differences)} values changed:\n" + "\n".join(differences[:40])
