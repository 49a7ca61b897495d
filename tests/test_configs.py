"""The config tree: every option composes and instantiates; invalid combinations fail clearly."""

import itertools

import pytest
import torch
from omegaconf import OmegaConf

from fgr2r.agents.base import Agent
from fgr2r.agents.registry import build_backbone, known_backbones
from fgr2r.errors import DataError
from fgr2r.models.subinstr import SubInstructionConfig
from fgr2r.run.config import CONFIG_DIR, compose, derive
from fgr2r.run.experiment import build_experiment

AGENTS = sorted(p.stem for p in (CONFIG_DIR / "agent").glob("*.yaml"))
FEATURES = sorted(p.stem for p in (CONFIG_DIR / "features").glob("*.yaml"))


def test_every_agent_yaml_has_a_registered_backbone():
    assert AGENTS == known_backbones()


# The official codes' schedules and sizes (each official ``train.py`` or ``param.py``), written out here.
OFFICIAL = {
    "seq2seq": {"batch_size": 100, "iterations": 20000, "max_steps": 20, "hidden": 512, "word_embedding": 256,
                "optimizer": "adam", "lr": 1e-4, "weight_decay": 5e-4},
    "speaker_follower": {"batch_size": 100, "iterations": 20000, "max_steps": 10, "hidden": 512,
                         "word_embedding": 300, "optimizer": "adam", "lr": 1e-4, "weight_decay": 5e-4},
    "selfmonitor": {"batch_size": 64, "iterations": 60000, "max_steps": 10, "hidden": 512, "word_embedding": 256,
                    "optimizer": "adam", "lr": 1e-4, "weight_decay": 0.0},
    "envdrop": {"batch_size": 64, "iterations": 80000, "max_steps": 35, "hidden": 512, "word_embedding": 256,
                "optimizer": "rmsprop", "lr": 1e-4, "weight_decay": 0.0},
}
# v^a_t, the visual input of the shifting module, for D = 196 object features: the view feature
# (Seq2Seq), g(u) of the chosen candidate (Self-Monitoring, 1024 wide), or the candidate's feature
# with its 128 angle features (Speaker-Follower, EnvDrop)
VISUAL = {"seq2seq": 196, "speaker_follower": 196 + 128, "selfmonitor": 1024, "envdrop": 196 + 128}


def test_every_agent_s_defaults_are_the_official_schedule_and_sizes():
    for agent, want in OFFICIAL.items():
        a = compose([f"agent={agent}"]).agent
        got = {"batch_size": a.batch_size, "iterations": a.iterations, "max_steps": a.params.max_steps,
               "hidden": a.params.hidden, "word_embedding": a.params.word_embedding,
               "optimizer": a.optimizer.name, "lr": a.optimizer.lr, "weight_decay": a.optimizer.weight_decay}
        assert got == pytest.approx(want), agent


@pytest.mark.parametrize("agent,subinstr,features", list(itertools.product(AGENTS, [False, True], FEATURES)))
def test_every_combination_composes_into_the_backbone_and_module_it_names(agent, subinstr, features):
    cfg = compose([f"agent={agent}", f"subinstr={str(subinstr).lower()}", f"features={features}"])
    assert cfg.agent.name == agent and cfg.subinstr is subinstr
    backbone = build_backbone(agent, OmegaConf.to_container(cfg.agent.params), 100, 196, subinstr)
    assert (backbone.state_dim, backbone.visual_dim, backbone.text_dim, backbone.max_steps) == \
        (512, VISUAL[agent], 512, OFFICIAL[agent]["max_steps"])
    sub = SubInstructionConfig(**OmegaConf.to_container(cfg.subinstr_module)) if subinstr else None
    model = Agent(backbone, sub)
    if not subinstr:
        assert model.subinstr is None
        return
    assert model.subinstr.cfg == SubInstructionConfig() and model.subinstr.cfg.is_paper  # the paper's module
    # W_c0 512 x 512, W_c1 (512 + v + 512) x 512, W_c3 10 x 32, W_c2 (32 + 512) x 1, all bias-free
    want = 512 * 512 + (512 + VISUAL[agent] + 512) * 512 + 10 * 32 + (32 + 512)
    assert sum(p.numel() for p in model.subinstr.parameters()) == want


def test_config_keys_match_the_component_dataclasses():
    from dataclasses import fields

    from fgr2r.agents.selfmonitor import SelfMonitorConfig
    from fgr2r.agents.seq2seq import Seq2SeqConfig
    from fgr2r.agents.speaker_follower import SpeakerFollowerConfig

    cfg = compose([])
    assert set(cfg.subinstr_module) == {f.name for f in fields(SubInstructionConfig)}
    assert set(compose(["agent=selfmonitor"]).agent.params) == {f.name for f in fields(SelfMonitorConfig)}
    assert set(compose(["agent=seq2seq"]).agent.params) == {f.name for f in fields(Seq2SeqConfig)}
    assert set(compose(["agent=speaker_follower"]).agent.params) == {f.name for f in fields(SpeakerFollowerConfig)}
    from fgr2r.agents.base import A2CConfig
    from fgr2r.agents.envdrop import EnvDropConfig

    envdrop = compose(["agent=envdrop"]).agent
    assert set(envdrop.params) == {f.name for f in fields(EnvDropConfig)}
    assert set(envdrop.a2c) == {f.name for f in fields(A2CConfig)}


def test_each_agent_s_composed_params_are_its_dataclass_s_defaults_and_its_file_states_none():
    # the backbone's dataclass is the one place of the official values: the agent's file names its
    # schema node and repeats none of them (A2C's values, in the file, equal A2CConfig's)
    from dataclasses import asdict

    from fgr2r.agents.base import A2CConfig
    from fgr2r.agents.envdrop import EnvDropConfig
    from fgr2r.agents.selfmonitor import SelfMonitorConfig
    from fgr2r.agents.seq2seq import Seq2SeqConfig
    from fgr2r.agents.speaker_follower import SpeakerFollowerConfig

    for agent, cls in [("selfmonitor", SelfMonitorConfig), ("seq2seq", Seq2SeqConfig),
                       ("speaker_follower", SpeakerFollowerConfig), ("envdrop", EnvDropConfig)]:
        assert OmegaConf.to_container(compose([f"agent={agent}"]).agent.params) == asdict(cls()), agent
        assert "params" not in OmegaConf.load(CONFIG_DIR / "agent" / f"{agent}.yaml"), agent
    assert OmegaConf.to_container(compose(["agent=envdrop"]).agent.a2c) == asdict(A2CConfig())


def test_the_synthetic_world_replaces_the_learning_rate_and_the_real_data_keeps_the_official_one(real_root, tmp_path):
    quiet = lambda *a: None  # noqa: E731
    real = derive(compose([f"data.root={real_root}", f"run_dir={tmp_path}"]), log=quiet)
    synthetic = derive(compose(["data.source=synthetic", f"run_dir={tmp_path}"]), log=quiet)
    kept = derive(compose(["data.source=synthetic", "data.synthetic_lr=null", f"run_dir={tmp_path}"]), log=quiet)
    assert (real.agent.optimizer.lr, synthetic.agent.optimizer.lr, kept.agent.optimizer.lr) == (1e-4, 1e-3, 1e-4)


@pytest.mark.parametrize("agent", ["selfmonitor", "seq2seq", "speaker_follower", "envdrop"])
def test_the_synthetic_world_trains_the_agent_s_small_sizes_and_the_real_data_the_official_ones(real_root, tmp_path,
                                                                                               agent):
    from dataclasses import asdict

    from fgr2r.conf.schema import BACKBONE_NODES

    official = OmegaConf.create({"params": asdict(BACKBONE_NODES[agent].cls()),
                                 "synthetic_params": OmegaConf.load(CONFIG_DIR / "agent" / f"{agent}.yaml").synthetic_params})
    lines = []
    real = derive(compose([f"agent={agent}", f"data.root={real_root}", f"run_dir={tmp_path}"]), log=lambda *a: None)
    synthetic = derive(compose([f"agent={agent}", "data.source=synthetic", f"run_dir={tmp_path}"]), log=lines.append)
    kept = derive(compose([f"agent={agent}", "data.source=synthetic", "data.synthetic_sizes=official",
                           f"run_dir={tmp_path}"]), log=lambda *a: None)
    assert real.agent.params == official.params == kept.agent.params
    assert official.synthetic_params and {**official.params, **official.synthetic_params} == synthetic.agent.params
    assert all(value < official.params[key] for key, value in official.synthetic_params.items())
    told = next(line for line in lines if "data.synthetic_sizes=small" in line)
    assert all(f"agent.params.{k}={v}" in told for k, v in official.synthetic_params.items())


def test_a_size_given_for_the_synthetic_world_stays_as_given(tmp_path):
    cfg = derive(compose(["agent=selfmonitor", "data.source=synthetic", "agent.params.hidden=32",
                          f"run_dir={tmp_path}"]), log=lambda *a: None)
    assert (cfg.agent.params.hidden, cfg.agent.params.projection) == (32, 256)  # the other sizes still small


def test_synthetic_params_naming_a_key_the_agent_lacks_is_one_error(tmp_path):
    with pytest.raises(DataError, match=r"field 'agent.synthetic_params.depth': names 'depth', which agent.params"):
        derive(compose(["agent=selfmonitor", "data.source=synthetic", "+agent.synthetic_params.depth=2",
                        f"run_dir={tmp_path}"]), log=lambda *a: None)


def test_augmentation_adds_its_pre_training_updates_to_the_agents_schedule(real_root, tmp_path):
    cfg = derive(compose([f"data.root={real_root}", f"run_dir={tmp_path}", "agent=speaker_follower",
                          f"augment.file={tmp_path / 'aug.json'}"]), log=lambda *a: None)
    assert cfg.iterations == 20000 + 50000


def test_derived_config_is_frozen(real_root, tmp_path):
    cfg = derive(compose([f"data.root={real_root}", f"run_dir={tmp_path}"]), log=lambda *a: None)
    assert cfg.iterations == 60000 and cfg.batch_size == 64 and cfg.device in ("cpu", "cuda")
    with pytest.raises(Exception):
        cfg.seed = 3


def test_unknown_agent_lists_the_known_ones():
    with pytest.raises(DataError, match=r"^field 'agent': unknown choice agent=selfmonitr; "
                                        "known: envdrop, selfmonitor, seq2seq, speaker_follower$"):
        compose(["agent=selfmonitr"])
    with pytest.raises(ValueError, match="unknown agent 'selfmonitr'; known: .*selfmonitor.*seq2seq"):
        build_backbone("selfmonitr", {}, 10, 10, False)


def test_selection_split_must_be_evaluated(real_root, tmp_path):
    with pytest.raises(ValueError, match="select.split=val_unseen is not among eval_splits"):
        derive(compose([f"data.root={real_root}", "eval_splits=[val_seen]", f"run_dir={tmp_path}"]), log=lambda *a: None)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message on a machine without CUDA")
def test_cuda_without_a_gpu_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="no CUDA device"):
        derive(compose(["device=cuda", f"run_dir={tmp_path}"]), log=lambda *a: None)


@pytest.mark.realdata
def test_subinstr_on_data_without_sub_instructions_fails_clearly(real_root, tmp_path):
    # R2R val_unseen has no FGR2R train file behind it, and "released" asks for exactly that
    cfg = derive(compose([f"data.root={real_root}", "subinstr=true", "data.train_subinstr=released",
                          "data.train_split=val_unseen_missing", f"run_dir={tmp_path}"]), log=lambda *a: None)
    with pytest.raises(DataError, match="FGR2R_val_unseen_missing.json"):
        build_experiment(cfg, log=lambda *a: None)


@pytest.mark.realdata
def test_resnet_features_without_the_converted_store_name_the_missing_directory(real_root, tmp_path):
    cfg = derive(compose([f"data.root={real_root}", "features=resnet152", f"run_dir={tmp_path}",
                          "data.max_train_episodes=4", "data.max_eval_episodes=4"]), log=lambda *a: None)
    with pytest.raises(DataError, match="ResNet-152-imagenet"):
        build_experiment(cfg, log=lambda *a: None)
