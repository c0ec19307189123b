"""Co-fine-tuning: demo clips, a tiny fine-tune that lowers the loss, the CLI, evaluation."""
import json

import numpy as np
import pytest
import torch

from moto_rl.data import Episode, episode_path, write_episode
from moto_rl.policy import DemoClips, MotoPolicy
from moto_rl.training.policy_train import FinetuneConfig, PolicyTask, build_policy, select_demos, train_policy
from moto_rl.training.trainer import OptimConfig, TrainerConfig
from tests.tiny_prior import SIZE, save_tiny_prior, tiny_prior


def demo(seed, length=12, frame_step=2, task="reach", success=True):
    """A demo whose actions are a function of its frames (so there is something to learn)."""
    rng = np.random.default_rng(seed)
    n = length // frame_step + 1
    base = rng.integers(30, 226, (n, 1, 1, 1))
    frames = np.clip(base + rng.integers(-30, 30, (n, SIZE, SIZE, 3)), 0, 255).astype(np.uint8)
    level = frames.reshape(n, -1).mean(1) / 127.5 - 1
    actions = np.repeat(level, frame_step)[:length, None] * np.array([1, -1, 0.5, 1], np.float32)
    return Episode(frames=frames, frame_index=np.arange(n, dtype=np.int32) * frame_step,
                   actions=actions.astype(np.float32), rewards=np.zeros(length, np.float32),
                   successes=(np.arange(length) >= length - 2) & success,
                   states=np.zeros((length + 1, 39), np.float32),
                   meta={"task": task, "policy": "expert", "seed": seed, "frame_step": frame_step,
                         "instruction": "reach the goal position"})


@pytest.fixture()
def demo_dir(tmp_path):
    for s in range(4):
        write_episode(episode_path(tmp_path / "demos", "reach", "expert", s), demo(s))
    write_episode(episode_path(tmp_path / "demos", "reach", "expert", 9), demo(9, success=False))
    return tmp_path / "demos"


def test_demo_clips_align_actions_and_motion():
    ep = demo(0, length=12, frame_step=2)
    ids = [np.arange(6 * 8).reshape(6, 8).astype(np.int16)]  # frame pairs (i, i+1) at dt=2
    clips = DemoClips([ep], ids, dt=2, steps=2, chunk=2)
    assert len(clips) == 6  # frames at env steps 0..10 have actions; the frame at 12 does not
    b = clips.get([4, 5])
    np.testing.assert_array_equal(b["actions"][0, 0].numpy(), ep.actions[8:10])
    np.testing.assert_array_equal(b["actions"][0, 1].numpy(), ep.actions[10:12])
    assert b["action_mask"][1].tolist() == [[1, 1], [0, 0]]  # past the end: masked
    assert b["latent_mask"][1].tolist() == [1, 0] and b["ids"][1, 0].tolist() == ids[0][5].tolist()


def test_select_demos_skips_failures_and_names_shortfall(demo_dir):
    eps = select_demos(demo_dir, "reach", "expert", 4)
    assert [e.meta["seed"] for e in eps] == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="holds 4 successful episodes; 5 are needed"):
        select_demos(demo_dir, "reach", "expert", 5)


@pytest.mark.parametrize("init", ["prior", "no-motion"])
def test_tiny_finetune_lowers_the_loss(demo_dir, tmp_path, init):
    prior = tiny_prior(dt=2, steps=3)
    cfg = FinetuneConfig(task="reach", demos=3, val_demos=1, data=str(demo_dir), init=init, eval_episodes=0,
                         train=TrainerConfig(out=str(tmp_path / init), steps=40, batch_size=8, eval_every=20,
                                             ckpt_every=20, progress=False),
                         optim=OptimConfig(lr=2e-3, warmup_steps=5))
    eps = select_demos(demo_dir, "reach", "expert", 3)
    start = build_policy(cfg, {"reach": "reach the goal position"}, 4, prior)
    from moto_rl.training.gpt_train import tokenize_episodes

    ids = tokenize_episodes(prior.tokenizer, eps, prior.dt) if init == "prior" else None
    clips = DemoClips(eps, ids, 2, cfg.steps, 2)
    task = PolicyTask(cfg, clips, None, torch.device("cpu"))
    batch = clips.get(list(range(len(clips))))
    batch["generator"] = torch.Generator().manual_seed(0)

    def loss(p):
        with torch.no_grad():
            batch["generator"] = torch.Generator().manual_seed(0)
            return float(task.loss(p.train(False), batch)[0])

    before = loss(start)
    trained = train_policy(cfg, prior)
    after = loss(trained)
    assert after < 0.85 * before, (before, after)
    again = MotoPolicy.from_pretrained(tmp_path / init)  # run folder -> OUT/final
    assert again.config.gpt.latent_motion_pred == (init == "prior")
    report = json.loads((tmp_path / init / "report.json").read_text())
    assert report["finished"] and "action_l1" in report["final"]


def test_finetune_config_rejects_bad_values():
    with pytest.raises(ValueError, match="unknown init 'pretrained'"):
        FinetuneConfig(init="pretrained")
    with pytest.raises(ValueError, match="demos must be >= 1"):
        FinetuneConfig(demos=0)
    with pytest.raises(ValueError, match="generate"):
        FinetuneConfig(init="no-motion", mode="generate")


def test_finetune_and_eval_cli(demo_dir, tmp_path, capsys):
    from moto_rl.cli import main

    prior_dir = save_tiny_prior(tmp_path / "prior", dt=2, steps=3)
    out = tmp_path / "run"
    assert main(["finetune-policy", "--task", "reach", "--demos", "2", "--val_demos", "0",
                 "--data", str(demo_dir), "--prior", str(prior_dir), "--eval_episodes", "1",
                 "--max_steps", "6", "--train.out", str(out), "--train.steps", "4",
                 "--train.progress", "false"]) == 0
    summary = json.loads((out / "eval_reach.json").read_text())
    assert summary["episodes"] == 1 and summary["lengths"][0] <= 6
    assert (out / "eval_reach.gif").stat().st_size > 0 and (out / "final" / "config.json").is_file()
    assert main(["eval", "--task", "reach", "--policy", str(out), "--episodes", "2", "--max_steps", "4",
                 "--gif_episodes", "1", "--out", str(tmp_path / "ev")]) == 0
    assert "success rate" in capsys.readouterr().out
    ev = json.loads((tmp_path / "ev" / "eval_reach.json").read_text())
    assert ev["episodes"] == 2 and 0.0 <= ev["success_rate"] <= 1.0 and ev["sample"] is False
    assert main(["eval", "--task", "reach", "--policy", str(out), "--episodes", "1", "--max_steps", "4",
                 "--gif_episodes", "0", "--out", str(tmp_path / "ev"), "--sample", "true"]) == 0
    sampled = json.loads((tmp_path / "ev" / "eval_reach_sampled.json").read_text())
    assert (sampled["sample"], sampled["mode"], sampled["execute_steps"]) == (True, "readout", 1)
    assert json.loads((tmp_path / "ev" / "eval_reach.json").read_text()) == ev  # the mean-action file is kept


def test_finetune_unknown_task_is_named(tmp_path):
    from moto_rl.commands.finetune_policy import run

    with pytest.raises(ValueError, match="drawer-opne"):
        run(FinetuneConfig(task="drawer-opne", data=str(tmp_path)))


def test_multi_task_finetune_conditions_on_each_instruction(tmp_path):
    data = tmp_path / "demos"
    for task, text in (("reach", "reach the goal position"), ("drawer-open", "open the drawer")):
        for s in range(2):
            ep = demo(s, task=task)
            ep.meta["instruction"] = text
            write_episode(episode_path(data, task, "expert", s), ep)
    cfg = FinetuneConfig(task="reach,drawer-open", demos=2, val_demos=0, data=str(data), eval_episodes=0,
                         train=TrainerConfig(out=str(tmp_path / "mt"), steps=3, batch_size=4, progress=False))
    policy = train_policy(cfg, tiny_prior(dt=2, steps=3))
    assert policy.config.tasks == {"reach": "reach the goal position", "drawer-open": "open the drawer"}
    f = np.stack([demo(0).frames[0]] * 2)
    a = policy.act_chunk(f, ["reach the goal position", "open the drawer"])
    assert not torch.allclose(a[0], a[1])  # same frame, different instruction, different actions


def test_sampled_eval_is_repeatable_centred_on_the_mean_and_refused_without_a_gaussian():
    from moto_rl.envs.evaluate import evaluate_policy

    torch.manual_seed(0)
    policy = MotoPolicy.from_prior(tiny_prior(dt=2, steps=3), act_dim=4,
                                   tasks={"reach": "reach the goal position"}).eval()
    kw = dict(task="reach", episodes=2, seed=7, max_steps=6, execute_steps=1, mode="readout")
    mean = evaluate_policy(policy, **kw).returns
    policy.set_std(float(np.exp(policy.config.log_std_min)))  # std 0.0067: the samples sit on the mean
    assert np.allclose(evaluate_policy(policy, sample=True, **kw).returns, mean, rtol=0, atol=0.02)
    policy.set_std(1.0)
    first, again = (evaluate_policy(policy, sample=True, **kw).returns for _ in range(2))
    assert first == again                                    # seeded by the episode's seed:
    assert evaluate_policy(policy, sample=True, **{**kw, "seed": 8, "episodes": 1}).returns == first[1:]
    assert not np.allclose(first, mean, rtol=0, atol=0.02)  # and the noise is there (0.1-0.2 apart)

    class MeanOnly:  # a policy with no Gaussian (the SB3 adapter, for instance)
        config, act_chunk = policy.config, policy.act_chunk

    with pytest.raises(ValueError, match="sample=True needs a policy with a Gaussian actor.*MeanOnly"):
        evaluate_policy(MeanOnly(), sample=True, **kw)
