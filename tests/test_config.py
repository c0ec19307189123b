import argparse
import dataclasses
from dataclasses import dataclass, field

import pytest

from moto_rl.config import add_config_arguments, config_from_args, find_preset, load_config, parse_overrides


@dataclass
class Inner:
    n_layer: int = 2
    lr: float = 1e-3


@dataclass
class Outer:
    name: str = "x"
    steps: int = 10
    model: Inner = field(default_factory=Inner)

    def __post_init__(self):
        if self.steps < 0:
            raise ValueError(f"steps must be >= 0, got {self.steps}")


def test_overrides_and_nesting():
    cfg = load_config(Outer, overrides={"steps": 3, "model.n_layer": 7})
    assert cfg.steps == 3 and cfg.model.n_layer == 7 and cfg.model.lr == 1e-3


def test_unknown_key_named():
    with pytest.raises(ValueError, match=r"unknown config key\(s\) \['model.depth'\]"):
        load_config(Outer, overrides={"model.depth": 3})


def test_type_errors_and_validation():
    with pytest.raises(ValueError, match="'steps' must be int"):
        load_config(Outer, overrides={"steps": "many"})
    with pytest.raises(ValueError, match="steps must be >= 0"):
        load_config(Outer, overrides={"steps": -1})


def test_exponent_without_a_dot_is_a_float(tmp_path):
    # YAML 1.1 (PyYAML) reads "1e-5" as a string; a float field takes it, a non-number still fails
    preset = tmp_path / "p.yaml"
    preset.write_text("model:\n  lr: 1e-5\n")
    assert load_config(Outer, preset=str(preset)).model.lr == 1e-5
    assert load_config(Outer, overrides=parse_overrides(["model.lr=3E-4"])).model.lr == 3e-4
    with pytest.raises(ValueError, match="'model.lr' must be float, got 'fast'"):
        load_config(Outer, overrides={"model.lr": "fast"})
    with pytest.raises(ValueError, match="'model.lr' must be float, got 'nan'"):
        load_config(Outer, overrides={"model.lr": "nan"})


def test_cli_flags(tmp_path):
    preset = tmp_path / "p.yaml"
    preset.write_text("steps: 5\nmodel:\n  lr: 0.5\n")
    parser = argparse.ArgumentParser()
    add_config_arguments(parser, Outer)
    args = parser.parse_args(["--config", str(preset), "--model.n_layer", "4", "--name", "run1"])
    cfg = config_from_args(Outer, args)
    assert (cfg.steps, cfg.model.lr, cfg.model.n_layer, cfg.name) == (5, 0.5, 4, "run1")


def test_shipped_presets_load():
    from moto_rl.envs.collect import CollectConfig

    cfg = load_config(CollectConfig, "collect")
    assert cfg.frame_step >= 1
    from moto_rl.training.tokenizer_train import TokenizerTrainConfig

    tok = load_config(TokenizerTrainConfig, "tokenizer/metaworld-fsq")  # every key valid
    assert (tok.model.quantizer, tok.optim.lr, tok.train.steps) == ("fsq", 0.0012, 4500)
    with pytest.raises(ValueError, match="not found; available presets"):
        find_preset("nope")


def test_command_presets_are_the_cli_defaults(monkeypatch):
    """configs/<command>.yaml applies when no --config is given; every key in it is valid."""
    import argparse

    from moto_rl.agents import TrainConfig
    from moto_rl.config import add_config_arguments, config_from_args, load_config
    from moto_rl.training.policy_train import FinetuneConfig

    for name, cls in (("train", TrainConfig), ("finetune-policy", FinetuneConfig)):
        parser = argparse.ArgumentParser()
        add_config_arguments(parser, cls)
        got = config_from_args(cls, parser.parse_args([]), default_preset=name)
        assert got == load_config(cls, name)
        flagged = config_from_args(cls, parser.parse_args(["--task", "door-open"]), default_preset=name)
        assert flagged.task == "door-open"
    # the preset's action_std (for ppo, sac and sil) does not stop the two algos that ignore it;
    # only a flag for it does
    parser = argparse.ArgumentParser()
    add_config_arguments(parser, TrainConfig)
    for flags in (["--algo", "bc"], ["--algo", "sb3-sac", "--reward", "env"]):
        cfg = config_from_args(TrainConfig, parser.parse_args(flags), default_preset="train")
        assert cfg.action_std == 0.1 and not cfg.explores
        with pytest.raises(ValueError, match=f"exploration noise: use --algo ppo, sac or sil, not {flags[1]}"):
            config_from_args(TrainConfig, parser.parse_args([*flags, "--action-std", "0.2"]), default_preset="train")
    assert config_from_args(TrainConfig, parser.parse_args(["--action-std", "0.2"]), default_preset="train").explores


def test_a_preset_extends_its_base(tmp_path):
    @dataclasses.dataclass
    class Inner:
        lr: float = 1.0
        n_layer: int = 2

    @dataclasses.dataclass
    class Outer:
        steps: int = 1
        name: str = "a"
        model: Inner = dataclasses.field(default_factory=Inner)

    (tmp_path / "root.yaml").write_text("steps: 5\nmodel:\n  lr: 0.5\n  n_layer: 3\n")
    (tmp_path / "mid.yaml").write_text(f"base: {tmp_path / 'root.yaml'}\nmodel:\n  n_layer: 4\n")
    (tmp_path / "leaf.yaml").write_text(f"base: {tmp_path / 'mid.yaml'}\nname: leaf\n")
    cfg = load_config(Outer, str(tmp_path / "leaf.yaml"), {"steps": 7})
    assert (cfg.steps, cfg.name, cfg.model.lr, cfg.model.n_layer) == (7, "leaf", 0.5, 4)  # nested keys merge
    (tmp_path / "root.yaml").write_text(f"base: {tmp_path / 'leaf.yaml'}\n")
    with pytest.raises(ValueError, match="is its own base: leaf.yaml -> mid.yaml -> root.yaml -> leaf.yaml"):
        load_config(Outer, str(tmp_path / "leaf.yaml"))
    (tmp_path / "root.yaml").write_text("base: [train]\n")
    with pytest.raises(ValueError, match=r"'base' in config preset .*root.yaml' names another preset, got \['train'\]"):
        load_config(Outer, str(tmp_path / "root.yaml"))
    (tmp_path / "root.yaml").write_text("base: nope\n")
    with pytest.raises(ValueError, match="'nope' not found; available presets"):
        load_config(Outer, str(tmp_path / "root.yaml"))


def _changed_keys(before: dict, after: dict) -> set[str]:
    return {k for k in before if before[k] != after[k]}


def test_the_two_stage_train_presets_change_only_their_own_keys():
    from moto_rl.agents import TrainConfig

    base = dataclasses.asdict(load_config(TrainConfig, "train"))
    for name, algo, own in (("train/bc", "bc", {"algo", "bc_schedule"}),
                            ("train/sil", "sil", {"algo", "bc_schedule", "self_imitation_top", "self_imitation_group",
                                                  "self_imitation_start", "self_imitation_demo_share", "self_imitation_keep"})):
        cfg = load_config(TrainConfig, name)
        got = dataclasses.asdict(cfg)
        assert cfg.algo == algo and _changed_keys(base, got) == own
        assert (got["frames"], got["max_steps"], got["ppo"]) == (base["frames"], base["max_steps"], base["ppo"])


def test_the_ppo_sil_preset_is_sil_plus_group_advantage_ppo():
    from moto_rl.agents import TrainConfig

    sil = dataclasses.asdict(load_config(TrainConfig, "train/sil"))
    cfg = load_config(TrainConfig, "train/ppo_sil")
    got = dataclasses.asdict(cfg)
    assert _changed_keys(sil, got) == {"algo", "ppo"}  # sil's kept set, untouched
    assert cfg.algo == "ppo" and cfg.self_imitation_group == 4 and cfg.self_imitation_keep == 128
    assert (cfg.ppo.lr, cfg.ppo.imitation_lr, cfg.ppo.advantage, cfg.ppo.advantage_norm) == (3e-6, 3e-5, "group", "batch")
    assert _changed_keys(sil["ppo"], got["ppo"]) == {"lr", "imitation_lr", "advantage", "advantage_norm"}
    with pytest.raises(ValueError, match="advantage 'group'.*--self-imitation-group >= 2"):
        load_config(TrainConfig, "train/ppo_sil", {"self_imitation_group": 1})


def test_key_value_overrides_parse_like_yaml_and_name_a_bad_item():
    assert parse_overrides(["ppo.lmbda=1.0", "steps=5", "name=a=b"]) == {"ppo.lmbda": 1.0, "steps": 5, "name": "a=b"}
    with pytest.raises(ValueError, match="KEY=VALUE.*'lmbda'"):
        parse_overrides(["lmbda"])
