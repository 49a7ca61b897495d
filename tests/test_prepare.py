"""What a run makes before it builds (fgr2r.run.prepare): each step runs only where the config needs
it, names its result, and a second run finds it in the cache instead of making it again."""

import pytest
from agent_fixtures import tiny_overrides

from fgr2r.data.graph import NavGraph
from fgr2r.run.config import compose, derive
from fgr2r.run.prepare import STEPS, PreparedData, prepare


def _cfg(root, tmp_path, subinstr, *extra):
    return derive(compose(tiny_overrides(root, "selfmonitor", subinstr, tmp_path / "run", extra=list(extra))),
                  log=lambda *a: None)


def test_the_steps_are_the_fields_of_what_prepare_returns():
    assert set(STEPS) <= set(PreparedData.__dataclass_fields__)


@pytest.mark.realdata
def test_a_config_that_needs_nothing_made_gets_nothing(real_root, tmp_path):
    cfg = _cfg(real_root, tmp_path, False, "features=random")
    said = []
    assert prepare(cfg, NavGraph.load(real_root), ["any"], ["val_seen"], log=said.append) == PreparedData()
    assert said == []


@pytest.mark.realdata
def test_the_module_s_training_file_is_the_one_the_config_names(real_root, tmp_path):
    cfg = _cfg(real_root, tmp_path, True, "features=random")  # data.train_subinstr=released, train split val_seen
    prepared = prepare(cfg, NavGraph.load(real_root), [], ["val_seen"], log=lambda *a: None)
    assert prepared.train_subinstr == real_root / "FGR2R" / "FGR2R_val_seen.json"
    assert prepare(cfg, NavGraph.load(real_root), [], ["val_seen"], with_train=False,
                   log=lambda *a: None).train_subinstr is None  # an evaluation needs no training file


@pytest.mark.realdata
def test_object_features_are_built_once_then_found_in_the_cache(real_root, tmp_path, monkeypatch):
    monkeypatch.setenv("FGR2R_CACHE", str(tmp_path / "cache"))
    cfg = _cfg(real_root, tmp_path, False)
    graph, scans = NavGraph.load(real_root), ["8WUmhLawc2A", "17DRP5sb8fy"]
    first, second = [], []
    made = prepare(cfg, graph, scans, ["val_seen"], log=first.append).object_features
    again = prepare(cfg, graph, scans, ["val_seen"], log=second.append).object_features
    assert made == again and (made / "vocabulary.json").is_file() and made.is_relative_to(tmp_path / "cache")
    assert any("building object features" in line for line in first) and second == []
