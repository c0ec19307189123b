"""RL fine-tuning: PPO and SAC updates with the imitation term, determinism, kill-and-resume,
the CLI, and bad flags. Everything runs on a tiny random prior at 32 px, a few dozen frames."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from moto_rl.agents import ImitationConfig, PPOConfig, SACConfig, TrainConfig
from moto_rl.agents.train import run
from moto_rl.data import episode_path, write_episode
from moto_rl.policy import MotoPolicy
from tests.test_policy.test_finetune import demo
from tests.tiny_prior import save_tiny_prior, tiny_prior


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    root = tmp_path_factory.mktemp("rl")
    save_tiny_prior(root / "prior", dt=2, steps=3)
    torch.manual_seed(0)
    MotoPolicy.from_prior(tiny_prior(dt=2, steps=3), tasks={"reach": "reach the goal position"}) \
        .save_pretrained(root / "policy")
    for s in range(3):
        write_episode(episode_path(root / "demos", "reach", "expert", s), demo(s))
    return root


def config(assets, out, algo="ppo", frames=32, **kw):
    base = dict(task="reach", algo=algo, reward="moto", policy=str(assets / "policy"), prior=str(assets / "prior"),
                frames=frames, max_steps=8, eval_every=16, eval_episodes=1, ckpt_every=16, out=str(out),
                progress=False, seed=3,
                demos=2, demo_data=str(assets / "demos"), bc_batch_size=4,
                ppo=PPOConfig(frames_per_batch=16, minibatch_size=8, epochs=2),
                sac=SACConfig(frames_per_batch=16, updates_per_batch=2, warmup_frames=16, batch_size=8))
    base.update(kw)
    return TrainConfig(**base)


def params(run_dir):
    return MotoPolicy.from_pretrained(run_dir / "final").state_dict()


def rl_run(cfg):
    """The ``RLRun`` that ``run(cfg)`` builds, for tests that look inside it before fitting."""
    from moto_rl.agents.loop import RLRun
    from moto_rl.agents.train import demo_clips
    from moto_rl.prior import MotoPrior

    policy, prior = MotoPolicy.from_pretrained(cfg.policy), MotoPrior.from_pretrained(cfg.prior)
    return RLRun(cfg, policy, prior, demo_clips(cfg, policy, prior))


@pytest.mark.parametrize("algo,terms", [("ppo", ["loss_objective", "loss_critic", "loss_entropy", "loss_imitation",
                                                 "clip_fraction", "approx_kl"]),
                                        ("sac", ["loss_actor", "loss_qvalue", "loss_alpha", "loss_imitation"])])
def test_one_update_has_every_loss_term_and_moves_the_policy(assets, tmp_path, algo, terms):
    report = run(config(assets, tmp_path / algo, algo, frames=16))
    row = report["train"][-1]
    for t in terms + ["bc_action", "bc_motion_ce"]:
        assert t in row and torch.isfinite(torch.tensor(row[t])), (t, row)
    assert row["bc_weight"] > 0
    before = MotoPolicy.from_pretrained(assets / "policy").state_dict()
    after = params(tmp_path / algo)
    moved = [k for k in before if not torch.equal(before[k], after[k])]
    assert "log_std" in moved and any(k.startswith("gpt.arm_head") for k in moved)
    assert report["pre_rl_success"] is not None and len(report["evals"]) == 2
    assert (tmp_path / algo / "success.png").is_file()


@pytest.fixture(scope="module")
def plain_runs(assets, tmp_path_factory):
    """One finished run per algorithm with the test config's defaults, for the tests that only read
    one: {algo: (report, run folder)}. Nothing may write into these folders."""
    root = tmp_path_factory.mktemp("plain")
    return {algo: (run(config(assets, root / algo, algo)), root / algo) for algo in ("ppo", "sac")}


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_same_seed_same_result(assets, tmp_path, algo, plain_runs):
    a, dir_a = plain_runs[algo]
    b = run(config(assets, tmp_path / "b", algo))
    assert a["train"] == b["train"]
    pa, pb = params(dir_a), params(tmp_path / "b")
    assert all(torch.equal(pa[k], pb[k]) for k in pa)


ANCHORED = PPOConfig(frames_per_batch=16, minibatch_size=8, epochs=2, ref_kl_coeff=0.5)
ANCHORED_SAC = SACConfig(frames_per_batch=16, updates_per_batch=2, warmup_frames=16, batch_size=8, ref_kl_coeff=0.5)


SELF_IMITATION = {"self_imitation_top": 0.5, "self_imitation_keep": 3}


# Three runs cover every resumable piece: PPO with the start-policy anchor and the kept self-imitation
# rollouts, SAC with the anchor and its replay buffer, grouped sil with the groups' seeds.
@pytest.mark.parametrize("algo,extra", [("ppo", {"ppo": ANCHORED, **SELF_IMITATION}),
                                        ("sac", {"sac": ANCHORED_SAC}),
                                        ("sil", {**SELF_IMITATION, "self_imitation_group": 2})])
def test_kill_and_resume_matches_an_unbroken_run(assets, tmp_path, algo, extra, monkeypatch):
    def cfg(*a, **kw):  # every run of this test carries the extra settings
        return config(*a, **{**extra, **kw})

    whole = run(cfg(assets, tmp_path / "whole", algo))
    from moto_rl.agents import loop

    calls = {"n": 0}
    real = loop.RLRun.save

    def crash_after_first_checkpoint(self):
        out = real(self)
        calls["n"] += 1
        if calls["n"] == 1:
            raise KeyboardInterrupt("killed")
        return out

    monkeypatch.setattr(loop.RLRun, "save", crash_after_first_checkpoint)
    with pytest.raises(KeyboardInterrupt):
        run(cfg(assets, tmp_path / "broken", algo))
    monkeypatch.setattr(loop.RLRun, "save", real)
    with pytest.raises(ValueError, match="--resume true"):
        run(cfg(assets, tmp_path / "broken", algo))
    with pytest.raises(ValueError, match="reward_context: 'chunked' -> 'sliding'"):
        run(cfg(assets, tmp_path / "broken", algo, resume=True, reward_context="sliding"))
    resumed = run(cfg(assets, tmp_path / "broken", algo, resume=True))
    assert resumed["train"] == whole["train"] and resumed["evals"] == whole["evals"]
    pw, pr = params(tmp_path / "whole"), params(tmp_path / "broken")
    assert all(torch.equal(pw[k], pr[k]) for k in pw)


class _TouchOnUnpickle:
    """Unpickling this creates a file: the proof that a loader ran code from the checkpoint."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        from pathlib import Path
        return Path.touch, (Path(self.marker),)


def test_a_sac_resume_runs_no_code_from_the_replay_buffers_pickle(assets, tmp_path):
    import pickle

    run(config(assets, tmp_path / "run", "sac", frames=16))
    [replay_pickle] = (tmp_path / "run" / "checkpoints").glob("*/replay/prefetch.pkl")  # torchrl writes it
    marker = tmp_path / "code_ran"
    replay_pickle.write_bytes(pickle.dumps({"version": 1, "queue": (_TouchOnUnpickle(marker),)}))
    with pytest.raises(ValueError, match="prefetch.pkl names or calls Python objects"):
        run(config(assets, tmp_path / "run", "sac", frames=32, resume=True))
    assert not marker.exists()


def test_pure_rl_and_env_reward(assets, tmp_path):
    report = run(config(assets, tmp_path / "pure", "ppo", frames=16, reward="env",
                        bc_weight=0, bc_final=0, motion_weight=0))
    assert "loss_imitation" not in report["train"][-1]


def test_zero_reward_control_pays_nothing_but_still_updates(assets, tmp_path):
    """--reward none: PPO + imitation with every reward 0 (the no-signal control); the imitation
    term still trains the policy."""
    report = run(config(assets, tmp_path / "zero", "ppo", reward="none"))
    rows = report["train"]
    assert rows and all(r["reward_mean"] == 0.0 and r["reward_std"] == 0.0 for r in rows)
    assert all(np.isfinite(r["loss_imitation"]) for r in rows)
    assert report["reward"] == "none"


def test_reward_cap_from_the_demos(assets, tmp_path, caplog):
    """--reward_cap demos: the run's MotoReward is capped at the demos' own per-pair values."""
    import logging

    from moto_rl.agents.loop import RLRun
    from moto_rl.agents.train import demo_clips
    from moto_rl.prior import MotoPrior

    cfg = config(assets, tmp_path / "cap", "ppo", reward_cap="demos")
    policy, prior = MotoPolicy.from_pretrained(cfg.policy), MotoPrior.from_pretrained(cfg.prior)
    with caplog.at_level(logging.INFO, logger="moto_rl.agents.loop"):
        run_ = RLRun(cfg, policy, prior, demo_clips(cfg, policy, prior))
    moto = run_.env.moto
    np.testing.assert_allclose(moto.cap, moto.reference_scores(demo_clips(cfg, policy, prior).episodes))
    assert "capped at the demos" in caplog.text
    run_.env.close()
    report = run(cfg)
    assert report["frames"] == 32


def test_time_left_ends_the_critics_state():
    """critic_time: the state the critics read ends in the fraction of the episode left, 1 at reset
    and 1 - t / max_steps after t steps; the pixels are untouched."""
    import moto_rl.envs as E
    from moto_rl.agents.environment import TimeLeft

    base = E.make("reach", image_size=32, max_episode_steps=8)
    env = TimeLeft(base, max_steps=8)
    try:
        obs, _ = env.reset(seed=0)
        d = base.observation_space["state"].shape[0]
        assert env.observation_space["state"].shape == (d + 1,) and obs["state"].shape == (d + 1,)
        assert obs["state"][-1] == 1.0 and env.observation_space.contains(obs)
        for t in range(1, 4):
            obs, *_ = env.step(env.action_space.sample())
            assert obs["state"][-1] == pytest.approx(1 - t / 8)
        assert obs["pixels"].shape == (32, 32, 3)
        obs, _ = env.reset(seed=1)
        assert obs["state"][-1] == 1.0
    finally:
        env.close()
    with pytest.raises(ValueError, match="'state' entry"):
        TimeLeft(E.make("reach", image_size=32, obs_mode="pixels"), max_steps=8)


def test_critic_warmup_and_time_left_in_a_run(assets, tmp_path):
    """--ppo.critic_warmup_batches 1: the first batch trains the critic (and the imitation term)
    only; from the second on PPO's objective is back. --critic-time: the critic reads one more
    input than the simulator state."""
    cfg = config(assets, tmp_path / "warm", "ppo", critic_time=True,
                 ppo=PPOConfig(frames_per_batch=16, minibatch_size=8, epochs=2, critic_warmup_batches=1))
    run_ = rl_run(cfg)
    state_dim = run_.env.seeded.observation_space["state"].shape[0]
    assert run_.env.torchrl.observation_spec["observation"].shape[-1] == state_dim + 1
    run_.env.close()
    first, second = run(cfg)["train"]
    assert "loss_objective" not in first and "loss_entropy" not in first
    assert np.isfinite(first["loss_critic"]) and np.isfinite(first["loss_imitation"])
    assert np.isfinite(second["loss_objective"])


def test_sac_critic_warmup_leaves_the_actor_to_imitation(assets, tmp_path):
    """--sac.critic_warmup_batches 1: the first batch of updates (the one that finds warmup_frames
    in the buffer) trains the critics and alpha; the actor follows Q from the second on."""
    sac = SACConfig(frames_per_batch=16, updates_per_batch=2, warmup_frames=16, batch_size=8, critic_warmup_batches=1)
    first, second = run(config(assets, tmp_path / "warm", "sac", sac=sac))["train"]
    assert "loss_actor" not in first and first["rl_step_fraction"] == 0.0
    assert np.isfinite(first["loss_qvalue"]) and np.isfinite(first["loss_imitation"])
    assert np.isfinite(second["loss_actor"]) and second["rl_step_fraction"] == 1.0


@pytest.mark.parametrize("cfg,critic_only", [
    (PPOConfig(frames_per_batch=100, minibatch_size=100, critic_warmup_batches=2), [True, True, False]),
    (PPOConfig(frames_per_batch=100, minibatch_size=100), [False, False, False]),
    # SAC's updates start at the first batch with 250 frames in the buffer: 300, then 400 is the second
    (SACConfig(frames_per_batch=100, warmup_frames=250, critic_warmup_batches=2), [True, True, False]),
])
def test_critic_warmup_counts_batches_from_the_first_update(cfg, critic_only):
    first = cfg.first_update_frames
    assert [cfg.critic_only(first + i * cfg.frames_per_batch) for i in range(3)] == critic_only


def test_reward_span_last_pays_the_last_window_only(assets, tmp_path):
    """--reward_span last: with 8-step episodes, dt 2 and 3-pair windows the 4 pairs are chunked
    1-3 | 4, so MotoReward pays pair 4 (env step 8) only."""
    cfg = config(assets, tmp_path / "span", "ppo", reward_span="last")
    run_ = rl_run(cfg)
    assert run_.env.moto.pay_from == 4
    run_.env.close()
    report = run(cfg)
    assert report["frames"] == 32 and all(np.isfinite(r["loss_objective"]) for r in report["train"])


@pytest.mark.parametrize("algo,anchored", [("ppo", {"ppo": ANCHORED}), ("sac", {"sac": ANCHORED_SAC})])
def test_reference_kl_anchors_to_the_frozen_start_policy(assets, tmp_path, algo, anchored, plain_runs):
    """--ppo.ref_kl_coeff / --sac.ref_kl_coeff: every update pays KL(policy || start policy) on its
    frames (PPO's batch, SAC's replay sample); the reference is a frozen copy of the start, so it
    is 0 until the policy moves and the reference's weights never change."""
    cfg = config(assets, tmp_path / "kl", algo, **anchored)
    run_ = rl_run(cfg)
    reference = run_.algo.anchor.reference
    assert reference.policy is not run_.policy and not any(p.requires_grad for p in reference.parameters())
    before = {k: v.clone() for k, v in reference.state_dict().items()}
    report = run_.fit()
    first, second = report["train"]
    assert 0 <= first["loss_ref_kl"] < second["loss_ref_kl"] and np.isfinite(second["loss_ref_kl"])
    assert all(torch.equal(before[k], v) for k, v in reference.state_dict().items())
    start = MotoPolicy.from_pretrained(assets / "policy").state_dict()
    assert all(torch.equal(start[k], v) for k, v in reference.policy.state_dict().items() if k in start)
    plain, _ = plain_runs[algo]
    assert "loss_ref_kl" not in plain["train"][-1]


def test_standardise_advantage_over_the_whole_batch():
    from tensordict import TensorDict

    from moto_rl.agents.ppo import standardise_advantage

    adv = torch.arange(12.0).reshape(2, 6, 1) * 3 + 5
    td = TensorDict({"advantage": adv.clone(), "value_target": adv.clone()}, batch_size=[2, 6])
    standardise_advantage(td)
    assert td["advantage"].shape == adv.shape and torch.equal(td["value_target"], adv)
    assert abs(float(td["advantage"].mean())) < 1e-6 and abs(float(td["advantage"].std()) - 1) < 1e-6


def test_group_advantage_is_the_return_minus_the_groups_mean():
    from tensordict import TensorDict

    from moto_rl.agents.ppo import group_advantage

    reward = torch.tensor([1.0, 2.0, 0.0, 0.0, 5.0, 1.0, 3.0, 3.0]).reshape(8, 1)  # 4 episodes of 2 steps
    td = TensorDict({"advantage": torch.zeros(8, 1), "next": TensorDict({"reward": reward}, [8])}, batch_size=[8])
    group_advantage(td, max_steps=2, group=2)
    # returns 3, 0 | 6, 6: group means 1.5 and 6
    assert td["advantage"].flatten().tolist() == [1.5, 1.5, -1.5, -1.5, 0.0, 0.0, 0.0, 0.0]


def test_group_advantages_reach_the_clipped_objective(assets, tmp_path):
    """--ppo.advantage group: the loss sees, for every frame, its episode's return minus its group's
    mean (two groups of one episode pair here: each pair's two values are opposite)."""
    cfg = config(assets, tmp_path / "grp", "ppo", frames=16, self_imitation_top=0.5, self_imitation_group=2,
                 ppo=PPOConfig(frames_per_batch=16, minibatch_size=8, epochs=2, advantage="group",
                               advantage_norm="none"))
    run_ = rl_run(cfg)
    loss, seen, batches = run_.algo.loss, [], []
    forward, update = loss.forward, run_.algo.update
    loss.forward = lambda td: (seen.append(td["advantage"].detach().clone()), forward(td))[1]
    run_.algo.update = lambda batch, frames: (batches.append(batch["next", "reward"].clone()),
                                              update(batch, frames))[1]
    report = run_.fit()
    assert np.isfinite(report["train"][-1]["loss_objective"])
    ret = batches[0].reshape(2, 8).sum(-1)
    expected = (ret - ret.mean()).repeat_interleave(8)
    assert float(expected.abs().max()) > 0  # MotoReward told the two tries apart
    adv = torch.cat(seen[:2]).flatten()  # the first epoch: each frame once, shuffled
    assert sorted(adv.tolist()) == pytest.approx(sorted(expected.tolist()), abs=1e-5)


def test_sac_group_credit_stores_each_episodes_relative_return_spread_over_its_steps(assets, tmp_path):
    """--sac.credit group: the replay buffer holds, for every frame, its episode's return minus its
    group's mean, over max_steps (two groups of one episode pair here); the collected batch, which
    self-imitation and the logs read, keeps MotoReward's own rewards."""
    sac = SACConfig(frames_per_batch=16, updates_per_batch=2, warmup_frames=16, batch_size=8, credit="group")
    cfg = config(assets, tmp_path / "grp", "sac", frames=16, self_imitation_top=0.5, self_imitation_group=2, sac=sac)
    run_ = rl_run(cfg)
    batches, update = [], run_.algo.update
    run_.algo.update = lambda batch, frames: (batches.append(batch), update(batch, frames))[1]
    report = run_.fit()
    assert np.isfinite(report["train"][-1]["loss_qvalue"]) and np.isfinite(report["train"][-1]["loss_actor"])
    reward = batches[0]["next", "reward"].reshape(2, 8)
    ret = reward.sum(-1)
    assert float((ret[0] - ret[1]).abs()) > 0  # MotoReward told the two tries apart
    stored = run_.algo.buffer[:]["next", "reward"].reshape(2, 8)
    expected = ((ret - ret.mean()) / 8).unsqueeze(-1).expand(2, 8)
    assert torch.allclose(stored, expected, atol=1e-6)
    assert float(stored.sum()) == pytest.approx(0.0, abs=1e-5)
    assert not torch.allclose(stored, reward)  # the collected batch kept its own rewards


@pytest.mark.parametrize("mode", ["minibatch", "batch", "none"])
def test_advantage_norm_decides_what_the_clipped_objective_sees(assets, tmp_path, mode):
    """--ppo.advantage_norm: torchrl standardises each minibatch ('minibatch'), or the update
    standardises the whole batch once ('batch'), or the raw GAE advantages reach the loss ('none')."""
    cfg = config(assets, tmp_path / mode, "ppo", frames=16,
                 ppo=PPOConfig(frames_per_batch=16, minibatch_size=8, epochs=2, advantage_norm=mode))
    run_ = rl_run(cfg)
    loss = run_.algo.loss
    assert loss.normalize_advantage == (mode == "minibatch")
    seen, forward = [], loss.forward
    loss.forward = lambda td: (seen.append(td["advantage"].detach().clone()), forward(td))[1]
    report = run_.fit()
    assert np.isfinite(report["train"][-1]["loss_objective"])
    first_epoch = torch.cat(seen[:2])  # 16 frames, minibatches of 8: the first epoch sees each frame once
    standardised = abs(float(first_epoch.mean())) < 1e-5 and abs(float(first_epoch.std()) - 1) < 1e-4
    assert standardised == (mode == "batch"), (mode, first_epoch.mean(), first_epoch.std())


def test_target_kl_stops_the_rl_steps_and_keeps_imitation(assets, tmp_path):
    """--ppo.target_kl: once a minibatch's approximate KL passes 1.5 x the target, the batch's
    remaining steps drop the clipped objective (critic and imitation only)."""
    free = run(config(assets, tmp_path / "free", "ppo", frames=16))
    tight = run(config(assets, tmp_path / "tight", "ppo", frames=16,
                       ppo=PPOConfig(frames_per_batch=16, minibatch_size=8, epochs=2, target_kl=1e-9)))
    assert free["train"][0]["rl_step_fraction"] == 1.0
    row = tight["train"][0]
    assert row["rl_step_fraction"] < 1.0 and row["approx_kl"] > 1.5e-9 and np.isfinite(row["loss_imitation"])
    before, after = MotoPolicy.from_pretrained(assets / "policy").state_dict(), params(tmp_path / "tight")
    assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith("gpt.arm_head"))
    free_params = params(tmp_path / "free")
    assert any(not torch.equal(free_params[k], after[k]) for k in after)


def test_imitation_only_control_steps_no_env(assets, tmp_path, monkeypatch):
    """--algo bc: PPO's number of optimizer steps per batch on the imitation term alone, virtual
    frames (the collector is never built), evaluations on the same cadence."""
    import torchrl.collectors

    def no_collector(*a, **k):
        raise AssertionError("bc must not collect")

    monkeypatch.setattr(torchrl.collectors, "Collector", no_collector)
    report = run(config(assets, tmp_path / "bc", "bc"))
    row = report["train"][-1]
    assert "loss_imitation" in row and not any(k in row for k in ("loss_objective", "loss_critic"))
    assert [e["frames"] for e in report["evals"]] == [0, 16, 32] and report["frames"] == 32
    before = MotoPolicy.from_pretrained(assets / "policy").state_dict()
    after = params(tmp_path / "bc")
    assert any(not torch.equal(before[k], after[k]) for k in after)


def test_filtered_self_imitation_collects_ranks_and_trains_imitation_only(assets, tmp_path, monkeypatch, capsys):
    """--algo sil: real rollouts (the success rate of each batch is logged), the reward's best join
    the clips, and the update is the imitation term alone: no RL loss, no critic."""
    from moto_rl.agents import self_imitation

    seen = []
    real_add = self_imitation.SelfImitation.add

    def spy(self, batch, *a, **k):
        seen.append(batch["next", "reward"].reshape(-1, 8).sum(-1))  # the returns it ranks
        return real_add(self, batch, *a, **k)

    monkeypatch.setattr(self_imitation.SelfImitation, "add", spy)
    report = run(config(assets, tmp_path / "sil", "sil", self_imitation_top=0.5, self_imitation_keep=3))
    rows = report["train"]
    assert len(seen) == 2 and all("success_rate" in r and "episode_return" in r for r in rows)
    assert all(torch.isfinite(r).all() and r.abs().sum() > 0 for r in seen)  # MotoReward paid them
    assert rows[-1]["sil_buffer"] >= 1 and "loss_imitation" in rows[-1]
    assert not any(k in r for r in rows for k in ("loss_objective", "loss_critic", "loss_actor"))
    before, after = MotoPolicy.from_pretrained(assets / "policy").state_dict(), params(tmp_path / "sil")
    assert any(not torch.equal(before[k], after[k]) for k in after if k.startswith("gpt.arm_head"))
    again = run(config(assets, tmp_path / "again", "sil", self_imitation_top=0.5, self_imitation_keep=3))
    assert again["train"] == report["train"]  # same seed, same run
    _check_sil_buffer_benchmark(tmp_path / "sil", tmp_path / "empty", monkeypatch, capsys)


def _check_sil_buffer_benchmark(run_dir, empty_dir, monkeypatch, capsys):
    """benchmarks/sil_buffer.py reads a sil run's kept episodes from its last checkpoint: its
    success share is the checkpoint's, its AUCs are in [0, 1] or nan; a folder with no checkpoint
    is refused by name."""
    import runpy
    import sys
    from pathlib import Path

    from moto_rl.ranking import auc
    from moto_rl.training.checkpoint import latest_checkpoint, load_state

    script = str(Path(__file__).parents[2] / "benchmarks" / "sil_buffer.py")
    assert runpy.run_path(script)["window_bounds"](125, 8, 8) == [(0, 64), (64, 125)]  # pairs 1-8, 9-15
    assert auc(np.array([2.0, 3.0]), np.array([1.0, 3.0])) == 0.625  # 3 wins, 1 tie of 4
    capsys.readouterr()  # drop what the sil runs printed
    monkeypatch.setattr(sys, "argv", ["sil_buffer.py", str(run_dir)])
    runpy.run_path(script, run_name="__main__")
    out = capsys.readouterr().out
    results = {k: float(v) for k, v in (line.split()[1:] for line in out.splitlines() if line.startswith("RESULT"))}
    assert set(results) == {"sil_buffer_success_0", "sil_buffer_auc_all_0", "sil_buffer_auc_last_window_0"}
    sil = load_state(latest_checkpoint(run_dir))["self_imitation"]
    assert results["sil_buffer_success_0"] == pytest.approx(sil["successes"].any(-1).float().mean().item(), abs=1e-3)
    assert all(np.isnan(v) or 0 <= v <= 1 for k, v in results.items() if "auc" in k)
    assert f"{sil['n']} kept" in out and "quantile" in out
    empty_dir.mkdir()
    monkeypatch.setattr(sys, "argv", ["sil_buffer.py", str(empty_dir)])
    with pytest.raises(SystemExit, match="no checkpoint"):
        runpy.run_path(script, run_name="__main__")


def test_final_episodes_evaluate_start_and_final_on_fresh_seeds(assets, tmp_path, monkeypatch):
    """--final-episodes: the start and the final policy on fresh seeds (100000 on) go into
    report.json; a rerun of the finished run reads them from their caches, and a run from the same
    start into another OUT (another seed) reads the start's from the cache beside the start."""
    import shutil

    import moto_rl.envs.evaluate as ev
    from moto_rl.agents.report import FRESH_EVAL_SEED, add_fresh_eval

    seeds = []
    real = ev.evaluate_policy

    def spy(policy, task, episodes, seed=1000, **kw):
        seeds.append(seed)
        return real(policy, task, episodes, seed=seed, **kw)

    monkeypatch.setattr(ev, "evaluate_policy", spy)
    start = tmp_path / "start"  # a copy: the shared assets' policy folder stays free of caches
    shutil.copytree(assets / "policy", start)
    out = tmp_path / "fresh"
    report = run(config(assets, out, "ppo", frames=16, final_episodes=2, policy=str(start)))
    fresh = report["fresh_eval"]
    assert fresh["episodes"] == 2 and fresh["seed"] == FRESH_EVAL_SEED
    assert 0.0 <= fresh["pre_rl_success"] <= 1.0 and 0.0 <= fresh["final_success"] <= 1.0
    assert json.loads((out / "report.json").read_text())["fresh_eval"] == fresh
    assert seeds.count(FRESH_EVAL_SEED) == 2  # start and final, apart from the training evaluations
    assert (start / "fresh_eval_reach_2ep_8steps.json").is_file() and (out / "final_eval_2ep_8steps.json").is_file()
    seeds.clear()
    again = run(config(assets, out, "ppo", frames=16, final_episodes=2, resume=True, policy=str(start)))
    assert again["fresh_eval"] == fresh and FRESH_EVAL_SEED not in seeds
    other = tmp_path / "other_run"  # another run from the same start (its final: a copy of this one's)
    shutil.copytree(out / "final", other / "final")
    cfg = config(assets, other, "ppo", frames=16, final_episodes=2, policy=str(start))
    copied = add_fresh_eval(cfg, start, {k: v for k, v in report.items() if k != "fresh_eval"})
    assert seeds.count(FRESH_EVAL_SEED) == 1  # its final only
    assert copied["fresh_eval"] == fresh


def test_start_eval_cache_falls_back_to_out_when_the_policy_folder_is_read_only(tmp_path, monkeypatch):
    import moto_rl.agents.report as report

    policy, out = tmp_path / "policy", tmp_path / "out"
    policy.mkdir()
    assert report.start_eval_cache(policy, "drawer-open", 100, 125, out) == \
        policy / "fresh_eval_drawer-open_100ep_125steps.json"
    # a read-only folder (os.access, since root may write whatever the mode bits say)
    monkeypatch.setattr(report.os, "access", lambda path, mode: Path(path) != policy)
    assert report.start_eval_cache(policy, "drawer-open", 100, 125, out) == \
        out / "pre_rl_eval_drawer-open_100ep_125steps.json"


def test_fresh_eval_cache_is_shared_by_relative_and_absolute_names(assets, tmp_path, monkeypatch):
    """The cache key holds the policy folder as an absolute path, a digest of its weights and the
    task: the same folder by another name is not evaluated again; another folder, new weights in
    the same folder or another task are."""
    import shutil

    import moto_rl.envs.evaluate as ev
    from moto_rl.agents.report import fresh_eval

    calls = []
    real = ev.evaluate_policy
    monkeypatch.setattr(ev, "evaluate_policy", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    cache = tmp_path / "eval.json"
    first = fresh_eval(assets / "policy", "reach", 1, 8, cache, 16)
    monkeypatch.chdir(assets)
    assert fresh_eval(Path("policy"), "reach", 1, 8, cache, 16) == first and len(calls) == 1
    fresh_eval(Path("policy"), "reach", 1, 8, cache, 32)  # another run length: evaluated again
    assert len(calls) == 2
    copy = tmp_path / "copy"
    shutil.copytree(assets / "policy", copy)
    fresh_eval(copy, "reach", 1, 8, cache, 16)
    fresh_eval(copy, "reach", 1, 8, cache, 16)
    assert len(calls) == 3
    policy = MotoPolicy.from_pretrained(copy)
    with torch.no_grad():
        next(policy.parameters()).add_(1.0)
    policy.save_pretrained(copy)  # new weights under the same name
    fresh_eval(copy, "reach", 1, 8, cache, 16)
    assert len(calls) == 4
    fresh_eval(copy, "button-press", 1, 8, cache, 16)  # another task
    assert len(calls) == 5


def test_success_by_start_bins_cached_per_episode_successes(assets, tmp_path, monkeypatch, capsys):
    """benchmarks/success_by_start.py: one success per fresh episode, binned by the object's x at
    reset, read from the start cache beside the policy or, for a run's final, the run's final cache;
    a policy evaluated once is not evaluated again; dm_control is refused."""
    import runpy
    import shutil

    import moto_rl.envs.evaluate as ev

    calls = []
    real = ev.evaluate_policy
    monkeypatch.setattr(ev, "evaluate_policy", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    policy = tmp_path / "run" / "final"
    shutil.copytree(assets / "policy", policy)
    main = runpy.run_path(str(Path(__file__).parents[2] / "benchmarks" / "success_by_start.py"))["main"]
    argv = [str(policy), "--task", "reach", "--episodes", "4", "--max-steps", "8", "--bins", "2"]
    main(argv)  # no report.json beside it yet: a start policy, cached in its folder
    lines = [ln.split() for ln in capsys.readouterr().out.splitlines() if ln.startswith("RESULT")]
    assert [ln[1] for ln in lines] == ["success_by_start_0_bin0", "success_by_start_0_bin1", "success_by_start_0"]
    start_cache = policy / "fresh_eval_reach_4ep_8steps.json"
    cache = json.loads(start_cache.read_text())
    assert len(cache["successes"]) == 4 and float(lines[-1][2]) == pytest.approx(np.mean(cache["successes"]))
    (policy.parent / "report.json").write_text(json.dumps({"frames": 16}))  # now also a run's final
    main(argv)
    assert len(calls) == 1  # the start cache still serves
    start_cache.unlink()
    import moto_rl.agents.report as report

    digests, real_digest = [], report.weights_digest
    monkeypatch.setattr(report, "weights_digest", lambda *a: digests.append(1) or real_digest(*a))
    main(argv)  # a miss: evaluated, its weights hashed once
    assert len(calls) == 2 and len(digests) == 1
    main(argv)
    assert len(calls) == 2 and (policy.parent / "final_eval_4ep_8steps.json").is_file()
    with pytest.raises(SystemExit):
        main([str(policy), "--task", "cheetah-run"])
    assert "is a dmc task" in capsys.readouterr().err


def test_self_imitation_keeps_the_best_ranked_rollouts_whatever_their_success():
    """Episodes are ranked by their reward return alone (success is only reported), stored like the
    demos (a frame every frame_step env steps, the executed, clipped actions) and join the clips."""
    import numpy as np
    from tensordict import TensorDict

    from moto_rl.agents.self_imitation import SelfImitation
    from moto_rl.policy import DemoClips

    demos = DemoClips([demo(s) for s in range(2)], None, dt=2, steps=2, chunk=2)
    sil = SelfImitation(demos, top=0.25, keep=2, frame_step=2, meta={"task": "reach", "instruction": "reach"})
    n, t = 4, 8
    reward = torch.zeros(n, t)
    reward[:, -1] = torch.tensor([1.0, 5.0, 3.0, 2.0])
    success = torch.zeros(n, t, dtype=torch.bool)
    success[[0, 2, 3], -1] = True  # the best-scored episode is the one that fails
    pixels = torch.arange(n * (t + 1), dtype=torch.uint8).repeat_interleave(32 * 32 * 3).reshape(n, t + 1, 32, 32, 3)
    action = torch.full((n * t, 4), 3.0)
    batch = TensorDict({"pixels": pixels[:, :-1].reshape(n * t, 32, 32, 3), "action": action,
                        "next": TensorDict({"reward": reward.reshape(-1, 1), "success": success.reshape(-1, 1),
                                            "pixels": pixels[:, 1:].reshape(n * t, 32, 32, 3)}, [n * t])}, [n * t])
    m = sil.add(batch, t, -np.ones(4, np.float32), np.ones(4, np.float32))
    assert m["sil_kept_batch"] == 1 and m["sil_kept_success"] == 0.0 and m["sil_buffer"] == 1
    ep = sil.episodes[0]
    assert list(ep.frame_index) == [0, 2, 4, 6, 8] and ep.frames[-1, 0, 0, 0] == (t + 1) + t  # episode 1's last frame
    assert ep.frames[1, 0, 0, 0] == (t + 1) + 2 and np.all(ep.actions == 1.0) and not ep.success
    assert len(sil.clips()) == len(demos) + 4  # its frames at steps 0..6 start samples
    for _ in range(2):
        sil.add(batch, t, -np.ones(4, np.float32), np.ones(4, np.float32))
    assert len(sil.episodes) == 2  # keep=2: the oldest dropped
    again = SelfImitation(demos, top=0.25, keep=2, frame_step=2, meta={"task": "reach", "instruction": "reach"})
    again.load_state_dict(sil.state_dict())
    assert again.returns == sil.returns and all(np.array_equal(a.frames, b.frames) and
                                                np.array_equal(a.actions, b.actions)
                                                for a, b in zip(again.episodes, sil.episodes))


def _sil_batch(n: int, t: int, returns: list[float]):
    from tensordict import TensorDict

    reward = torch.zeros(n, t)
    reward[:, -1] = torch.tensor(returns)
    pixels = torch.zeros(n * t, 32, 32, 3, dtype=torch.uint8)
    return TensorDict({"pixels": pixels, "action": torch.zeros(n * t, 4),
                       "next": TensorDict({"reward": reward.reshape(-1, 1),
                                           "success": torch.zeros(n * t, 1, dtype=torch.bool),
                                           "pixels": pixels}, [n * t])}, [n * t])


def test_self_imitation_start_waits_for_ranked_episodes_and_resumes_the_count():
    from moto_rl.agents.self_imitation import SelfImitation
    from moto_rl.policy import DemoClips

    demos = DemoClips([demo(s) for s in range(2)], None, dt=2, steps=2, chunk=2)
    lo, hi = -np.ones(4, np.float32), np.ones(4, np.float32)
    sil = SelfImitation(demos, top=0.25, keep=8, frame_step=2, meta={"task": "reach", "instruction": "reach"},
                        start=8)
    m = sil.add(_sil_batch(4, 8, [1.0, 5.0, 3.0, 2.0]), 8, lo, hi)
    assert m["sil_kept_batch"] == 0 and not sil.episodes and sil.clips() is demos  # 4 ranked < 8
    assert "sil_kept_success" not in m  # nothing kept: no rate, rather than a 0 that drags its means down
    again = SelfImitation(demos, top=0.25, keep=8, frame_step=2, meta={"task": "reach", "instruction": "reach"},
                          start=8)
    again.load_state_dict(sil.state_dict())
    assert again.ranked == 4
    m = again.add(_sil_batch(4, 8, [1.0, 6.0, 3.0, 2.0]), 8, lo, hi)
    assert m["sil_kept_batch"] == 1 and len(again.episodes) == 1  # 8 ranked: the 6.0 episode is in the top 0.25


def test_self_imitation_floor_keeps_the_start_policys_bar_when_the_returns_fall():
    """Without the floor the cut follows the last 64 returns down, and a worse policy's episodes
    clear it; with it the first 64 ranked episodes' cut stays the lowest bar, also after a resume."""
    from moto_rl.agents.self_imitation import RANK_WINDOW, SelfImitation
    from moto_rl.policy import DemoClips

    demos = DemoClips([demo(s) for s in range(2)], None, dt=2, steps=2, chunk=2)
    lo, hi = -np.ones(4, np.float32), np.ones(4, np.float32)
    good, worse = [5.0, 4.0, 6.0, 3.0], [1.0, 2.0, 0.5, 3.0]
    kept = {}
    for floor in (False, True):
        sil = SelfImitation(demos, top=0.5, keep=64, frame_step=2, meta={"task": "reach", "instruction": "reach"},
                            floor=floor)
        for _ in range(RANK_WINDOW // 4):  # the start policy's window: cut 4.5
            m = sil.add(_sil_batch(4, 8, good), 8, lo, hi)
        assert m["sil_threshold"] == 4.5 and m["sil_kept_batch"] == 2  # the two cuts agree until the policy changes
        if floor:
            sil, resumed = SelfImitation(demos, top=0.5, keep=64, frame_step=2, floor=True,
                                         meta={"task": "reach", "instruction": "reach"}), sil
            sil.load_state_dict(resumed.state_dict())
        for _ in range(RANK_WINDOW // 4):  # the policy gets worse: the window's own cut falls to 1.5
            m = sil.add(_sil_batch(4, 8, worse), 8, lo, hi)
        kept[floor] = m["sil_kept_batch"]
        assert m["sil_threshold"] == (4.5 if floor else 1.5)
        assert (m.get("sil_floor") == 4.5) if floor else "sil_floor" not in m
    assert kept == {False: 2, True: 0}  # the worse policy's 2.0 and 3.0 get in only without the floor
    old = sil.state_dict()
    del old["first"]  # a checkpoint from before the floor existed
    with pytest.raises(ValueError, match="resume it without the flag"):
        SelfImitation(demos, top=0.5, keep=64, frame_step=2, meta={}, floor=True).load_state_dict(old)
    SelfImitation(demos, top=0.5, keep=64, frame_step=2, meta={}).load_state_dict(old)  # without the floor it loads


def test_self_imitation_demo_share_fixes_the_demos_part_of_each_batch():
    from moto_rl.agents.self_imitation import SelfImitation, SharedClips
    from moto_rl.policy import DemoClips

    demos = DemoClips([demo(s) for s in range(2)], None, dt=2, steps=2, chunk=2)
    lo, hi = -np.ones(4, np.float32), np.ones(4, np.float32)
    for share, kind in ((0.0, DemoClips), (0.75, SharedClips)):
        sil = SelfImitation(demos, top=0.5, keep=64, frame_step=2, meta={"task": "reach", "instruction": "reach"},
                            demo_share=share)
        for _ in range(4):  # 8 kept episodes of 4 samples: they outnumber the demos' samples 4 to 1
            sil.add(_sil_batch(4, 8, [1.0, 5.0, 3.0, 2.0]), 8, lo, hi)
        clips = sil.clips()
        assert type(clips) is kind and len(clips) == len(demos) + 4 * len(sil.episodes)
        idx = clips.sample(400, torch.Generator().manual_seed(0))
        from_demos = sum(i < len(demos) for i in idx) / len(idx)
        if share:
            assert from_demos == share and max(idx) < len(clips)
        else:
            assert from_demos < 0.4  # uniform: the kept samples dominate


def test_self_imitation_groups_keep_only_each_groups_best():
    """group 2: episodes (0, 1) and (2, 3) share a start state; a group's best is kept if it clears
    the threshold, its runner-up never, however high it ranks overall."""
    from moto_rl.agents.self_imitation import SelfImitation
    from moto_rl.policy import DemoClips

    demos = DemoClips([demo(s) for s in range(2)], None, dt=2, steps=2, chunk=2)
    lo, hi = -np.ones(4, np.float32), np.ones(4, np.float32)
    kept = {}
    for group in (1, 2):
        sil = SelfImitation(demos, top=0.75, keep=8, frame_step=2, meta={"task": "reach", "instruction": "reach"},
                            group=group)
        m = sil.add(_sil_batch(4, 8, [5.0, 4.0, 1.0, 3.0]), 8, lo, hi)  # threshold: 2.5
        kept[group] = sorted(float(e.rewards.sum()) for e in sil.episodes)
        assert m["sil_kept_batch"] == len(kept[group])
    assert kept == {1: [3.0, 4.0, 5.0], 2: [3.0, 5.0]}  # 4.0 ranks second overall but second in its group
    sil = SelfImitation(demos, top=0.75, keep=8, frame_step=2, meta={"task": "reach", "instruction": "reach"},
                        group=3)
    with pytest.raises(ValueError, match="4 episodes does not split into groups of 3"):
        sil.add(_sil_batch(4, 8, [5.0, 4.0, 1.0, 3.0]), 8, lo, hi)
    assert sil.returns == [] and sil.ranked == 0  # a rejected batch leaves the ranking window as it was
    with pytest.raises(ValueError, match="group must be >= 1"):
        SelfImitation(demos, top=0.75, keep=8, frame_step=2, meta={}, group=0)


def test_grouped_resets_repeat_each_seed():
    """repeat k: k consecutive episodes start from one reset seed, counted from the frames, so a
    resumed run (which restores the frame counter) continues the same sequence."""
    import gymnasium as gym

    from moto_rl.agents.environment import FrameSeededResets

    class Seeds(gym.Env):
        observation_space = gym.spaces.Box(0, 1, (1,))
        action_space = gym.spaces.Box(-1, 1, (1,))

        def __init__(self):
            self.seeds = []

        def reset(self, *, seed=None, options=None):
            self.seeds.append(seed)
            return np.zeros(1, np.float32), {}

        def step(self, action):
            return np.zeros(1, np.float32), 0.0, False, False, {}

    def episode_seeds(env, n, steps=4):
        for _ in range(n):
            env.reset(seed=123)  # ignored: the frame counter decides
            for _ in range(steps):
                env.step(np.zeros(1, np.float32))
        return env.env.seeds

    old = dict(stride=1)  # the runs recorded before reset_seed_stride: seed + episode
    assert episode_seeds(FrameSeededResets(Seeds(), seed=10, max_steps=4, repeat=3, **old), 7) == [10, 10, 10, 11, 11, 11, 12]
    assert episode_seeds(FrameSeededResets(Seeds(), seed=10, max_steps=4, **old), 3) == [10, 11, 12]
    assert episode_seeds(FrameSeededResets(Seeds(), seed=10, max_steps=4, frames=16, repeat=3, **old), 3) == [11, 11, 12]
    # the default: seeds 2 and 3 start from disjoint states (with stride 1 they shared all but one)
    two, three = (episode_seeds(FrameSeededResets(Seeds(), seed=s, max_steps=4, repeat=2), 6) for s in (2, 3))
    assert two == [2_000_000] * 2 + [2_000_001] * 2 + [2_000_002] * 2 and not set(two) & set(three)
    with pytest.raises(ValueError, match="repeat must be >= 1"):
        FrameSeededResets(Seeds(), seed=10, max_steps=4, repeat=0)
    with pytest.raises(ValueError, match="stride must be >= 1 reset seeds between run seeds, got 0"):
        FrameSeededResets(Seeds(), seed=10, max_steps=4, stride=0)


@pytest.mark.parametrize("shape", [{}, {"self_imitation_demo_share": 0.5}])
def test_self_imitation_in_a_run_logs_what_it_keeps(assets, tmp_path, shape):
    report = run(config(assets, tmp_path / "sil", "ppo", self_imitation_top=0.5, self_imitation_keep=3, **shape))
    rows = report["train"]
    assert all(0 <= r["sil_kept_success"] <= 1 for r in rows if r["sil_kept_batch"])
    assert all(r["sil_buffer"] <= 3 and ("sil_kept_success" in r) == (r["sil_kept_batch"] > 0) for r in rows)
    assert rows[-1]["sil_buffer"] >= 1


def test_cli_smoke(assets, tmp_path, capsys):
    from moto_rl.cli import main

    out = tmp_path / "cli"
    assert main(["train", "--task", "reach", "--algo", "ppo", "--policy", str(assets / "policy"),
                 "--prior", str(assets / "prior"), "--frames", "200", "--max_steps", "20", "--eval_every", "200",
                 "--ckpt_every", "100", "--eval_episodes", "1", "--ppo.frames_per_batch", "100",
                 "--ppo.minibatch_size", "50", "--ppo.epochs", "1", "--demos", "2", "--bc-batch-size", "4",
                 "--demo-data", str(assets / "demos"), "--bc-weight", "0.5", "--out", str(out), "--progress", "false",
                 "--reward", "moto+success", "--final-episodes", "2"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["frames"] == 200 and len(report["train"]) == 2
    assert report["fresh_eval"]["episodes"] == 2
    assert "success" in capsys.readouterr().out and list((out / "tb").iterdir())


@pytest.mark.parametrize("flags,message", [
    (["--algo", "dqn"], "unknown algo 'dqn'"),
    (["--reward", "likelihood"], "unknown reward 'likelihood'"),
    (["--algo", "sb3-sac"], "--reward env"),
    (["--max_steps", "300"], "multiple of max_steps"),
    (["--bc-schedule", "cosine"], "unknown bc schedule 'cosine'"),
    (["--bc-weight", "-1"], "bc weight must be >= 0"),
    (["--eval_every", "1500"], "multiple of the ppo frames_per_batch"),
    (["--reward-context", "tumbling"], "unknown reward_context 'tumbling'"),
    (["--reward-cap", "expert"], "unknown reward_cap 'expert'; allowed: ['none', 'demos']"),
    (["--reward", "env", "--reward-cap", "demos"], "--reward_cap demos caps MotoReward"),
    (["--reward", "none", "--reward-cap", "demos"], "--reward_cap demos caps MotoReward"),
    (["--reward-span", "first"], "unknown reward_span 'first'; allowed: ['all', 'last']"),
    (["--reward", "env", "--reward-span", "last"], "--reward_span last picks the pairs MotoReward pays"),
    (["--precision", "fp16"], "unknown precision 'fp16'; allowed: ['fp32', 'bf16']"),
    (["--algo", "bc", "--bc-weight", "0", "--bc-final", "0", "--motion-weight", "0"], "--algo bc trains on"),
    (["--sac.std_lr", "-0.1"], "sac std_lr must be >= 0, got -0.1"),
    (["--ppo.gamma", "1.5"], "ppo gamma must be in (0, 1], got 1.5"),
    (["--ppo.critic_warmup_batches", "-1"], "ppo critic_warmup_batches must be >= 0, got -1"),
    (["--sac.critic_warmup_batches", "-2"], "sac critic_warmup_batches must be >= 0, got -2"),
    (["--sac.ref_kl_coeff", "-1"], "sac ref_kl_coeff must be >= 0, got -1"),
    (["--ppo.ref_kl_coeff", "-0.1"], "ppo ref_kl_coeff must be >= 0, got -0.1"),
    (["--ppo.target_kl", "-0.01"], "ppo target_kl must be >= 0, got -0.01"),
    (["--ppo.advantage", "critic"], "ppo advantage must be one of ('gae', 'group'), got 'critic'"),
    (["--ppo.advantage", "group"], "ppo advantage 'group' compares the tries of one start state"),
    (["--sac.credit", "episode"], "sac credit must be one of ('step', 'group'), got 'episode'"),
    (["--algo", "sac", "--sac.credit", "group"], "sac credit 'group' compares the tries of one start state: it needs "
                                                 "--algo sac and --self-imitation-group >= 2"),
    (["--sac.credit", "group", "--self-imitation-top", "0.5", "--self-imitation-group", "4"],
     "sac credit 'group' compares the tries of one start state: it needs --algo sac"),
    (["--ppo.advantage_norm", "episode"], "ppo advantage_norm must be one of ('minibatch', 'batch', 'none'), got 'episode'"),
    (["--sac.critic_lr", "0"], "sac critic_lr must be > 0, got 0"),
    (["--final-episodes", "-5"], "final_episodes must be >= 0, got -5"),
    (["--reset-seed-stride", "0"], "reset_seed_stride must be >= 1, got 0"),
    (["--seed", "3000"], "seed 3000 with reset_seed_stride 1000000 gives reset seeds up to 3000000400; allowed"),
    (["--seed", "-1"], "seed -1 with reset_seed_stride 1000000"),
    (["--self-imitation-top", "1.5"], "self_imitation_top must be in [0, 1), got 1.5"),
    (["--algo", "bc", "--self-imitation-top", "0.2"], "self-imitation learns from rollouts"),
    (["--algo", "sil"], "--algo sil imitates the rollouts the reward ranks highest"),
    (["--algo", "sil", "--self-imitation-top", "0.2", "--reward", "none"], "--reward none gives it nothing to rank"),
    (["--algo", "sil", "--self-imitation-top", "0.2", "--bc-weight", "0", "--bc-final", "0", "--motion-weight", "0"],
     "--algo sil trains on the imitation term alone"),
    (["--ppo.imitation_lr", "3e-5", "--bc-weight", "0", "--bc-final", "0", "--motion-weight", "0"],
     "--ppo.imitation_lr 3e-05 steps the imitation term, which is off"),
    (["--algo", "sac", "--sac.imitation_lr", "3e-5", "--bc-weight", "0", "--bc-final", "0", "--motion-weight", "0"],
     "--sac.imitation_lr 3e-05 steps the imitation term, which is off"),
    (["--action-std", "-0.1"], "action_std must be > 0 (or 0 to keep the policy's), got -0.1"),
    (["--algo", "bc", "--action-std", "0.1"], "action_std sets the Moto actor's exploration noise"),
    (["--self-imitation-top", "0.2", "--bc-weight", "0", "--bc-final", "0", "--motion-weight", "0"],
     "self-imitation trains through the imitation term"),
    (["--self-imitation-top", "0.2", "--self-imitation-demo-share", "1"],
     "self_imitation_demo_share must be in [0, 1), got 1.0"),
    (["--self-imitation-top", "0.2", "--self-imitation-start", "-64"],
     "self_imitation_start must be >= 0 episodes, got -64"),
    (["--self-imitation-start", "64"], "turn it on with --self-imitation-top"),
    (["--self-imitation-group", "4"], "turn it on with --self-imitation-top"),
    (["--self-imitation-floor", "true"], "turn it on with --self-imitation-top"),
    (["--self-imitation-top", "0.2", "--self-imitation-group", "0"],
     "self_imitation_group must be >= 1 episodes per start state, got 0"),
    (["--self-imitation-top", "0.2", "--self-imitation-group", "3", "--max_steps", "125",
      "--ppo.frames_per_batch", "2000"], "self_imitation_group (3) must divide the episodes per batch (16"),
])
def test_bad_flags_are_rejected(flags, message, capsys):
    from moto_rl.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["train", *flags])
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_bf16_autocast_keeps_the_actor_close_and_fp32(assets, tmp_path):
    from moto_rl.agents.modules import MotoActorNet

    policy = MotoPolicy.from_pretrained(assets / "policy").eval()
    pixels = torch.randint(0, 256, (8, policy.config.image_size, policy.config.image_size, 3), dtype=torch.uint8)
    fp32, bf16 = MotoActorNet(policy, "reach the goal position"), MotoActorNet(policy, "reach the goal position", "bf16")
    with torch.no_grad():
        loc32, scale32 = fp32(pixels)
        loc16, scale16 = bf16(pixels)
        assert torch.equal(bf16(pixels[:1])[0], fp32(pixels[:1])[0])  # a collection step stays fp32
    assert loc16.dtype == scale16.dtype == torch.float32
    assert not torch.equal(loc16, loc32)  # the autocast is really on
    assert torch.allclose(loc16, loc32, atol=0.05) and torch.allclose(scale16, scale32, rtol=0.05)
    report = run(config(assets, tmp_path / "bf16", "sac", frames=16, precision="bf16"))
    assert all(torch.isfinite(torch.tensor(report["train"][-1][k])) for k in ("loss_actor", "loss_imitation"))


def test_bf16_on_a_cpu_without_native_bf16_warns(tmp_path):
    from moto_rl.agents.modules import cpu_flags, precision_warning

    info = tmp_path / "cpuinfo"
    info.write_text("processor : 0\nflags : fpu sse2 avx2 fma\n")
    avx2 = cpu_flags(str(info))
    assert {"avx2", "fma"} <= avx2 and cpu_flags(str(tmp_path / "missing")) is None
    assert "without AMX-BF16 or AVX512-BF16" in precision_warning("bf16", "cpu", avx2)
    assert precision_warning("bf16", "cpu", avx2 | {"amx_bf16"}) is None
    assert precision_warning("bf16", "cpu", avx2 | {"avx512_bf16"}) is None
    assert precision_warning("fp32", "cpu", avx2) is None
    assert precision_warning("bf16", "cuda:0", avx2) is None  # GPUs have bf16
    assert precision_warning("bf16", "cpu", None) is None  # flags unknown: no guess


def test_unknown_task_is_named(tmp_path):
    with pytest.raises(ValueError, match="drawer-opne"):
        run(TrainConfig(task="drawer-opne", out=str(tmp_path)))


def test_bc_schedules():
    lin = ImitationConfig(weight=1.0, final=0.0, schedule="linear", decay_frames=100)
    assert (lin.weight_at(0), lin.weight_at(50), lin.weight_at(500)) == (1.0, 0.5, 0.0)
    exp = ImitationConfig(weight=1.0, final=0.01, schedule="exp", decay_frames=100)
    assert exp.weight_at(50) == pytest.approx(0.1)
    assert ImitationConfig(schedule="constant").weight_at(10**6) == 1.0


def test_horizon_warning_names_the_demo_length():
    from moto_rl.agents.train import horizon_warning

    assert horizon_warning(125, "moto", [102, 108]) is None
    assert "shorter than the longest expert demo (108" in horizon_warning(100, "moto", [102, 108])
    assert "more than 1.5x the longest expert demo (108" in horizon_warning(200, "moto", [102, 108])
    assert horizon_warning(200, "env", [102, 108]) is None  # the env reward has no such horizon
    assert horizon_warning(200, "moto", []) is None


def test_pure_rl_runs_read_the_demo_lengths_from_metadata(assets, tmp_path):
    from moto_rl.agents.train import recorded_demo_lengths
    from moto_rl.data import read_episode

    on_disk = sorted(p for p in (assets / "demos" / "reach" / "expert").glob("*.npz"))
    expected = [read_episode(p).length for p in on_disk if read_episode(p).success]
    assert expected and recorded_demo_lengths(assets / "demos", "reach") == expected
    assert recorded_demo_lengths(assets / "demos", "drawer-open") == []
    assert recorded_demo_lengths(tmp_path / "none", "reach") == []


def test_the_action_std_gets_its_own_learning_rate(assets):
    from moto_rl.agents.updates import actor_optimizer

    policy = MotoPolicy.from_pretrained(assets / "policy")
    assert [g["lr"] for g in actor_optimizer(policy, 1e-5).param_groups] == [1e-5]
    groups = actor_optimizer(policy, 1e-5, std_lr=1e-2).param_groups
    assert [g["lr"] for g in groups] == [1e-5, 1e-2] and groups[1]["params"] == [policy.log_std]
    assert sum(len(g["params"]) for g in groups) == sum(1 for p in policy.parameters() if p.requires_grad)
    with pytest.raises(ValueError, match="ppo std_lr must be >= 0"):
        PPOConfig(std_lr=-1.0)


def test_action_std_sets_the_start_noise_and_a_resume_keeps_the_trained_one(assets, tmp_path, monkeypatch):
    from moto_rl.agents import loop

    assert not torch.allclose(MotoPolicy.from_pretrained(assets / "policy").std(), torch.tensor(0.1))
    ppo = PPOConfig(frames_per_batch=16, minibatch_size=8, epochs=2, std_lr=0.05)
    run(config(assets, tmp_path / "run", action_std=0.1, ppo=ppo))
    trained = MotoPolicy.from_pretrained(tmp_path / "run" / "final").std()
    # started at 0.1 and trained from there (8 Adam steps at std_lr 0.05 move log_std by at most 0.4)
    assert not torch.allclose(trained, torch.tensor(0.1)) and torch.allclose(trained, torch.tensor(0.1), rtol=0.3)
    seen, resume = [], loop.RLRun.resume
    monkeypatch.setattr(loop.RLRun, "resume", lambda self: (resume(self), seen.append(self.policy.std().clone()))[0])
    run(config(assets, tmp_path / "run", action_std=0.1, ppo=ppo, frames=48, resume=True))
    assert torch.equal(seen[0], trained)  # the checkpoint's std, not 0.1 again
    with pytest.raises(ValueError, match="action_std 1e-05 is outside the policy's range"):
        run(config(assets, tmp_path / "tiny", action_std=1e-5))


def _run_config_without(assets, run_dir, *keys):
    """A run's run_config.json as written before the settings ``keys`` existed ("ppo.std_lr": nested)."""
    from moto_rl.agents.config import check_run_config

    check_run_config(config(assets, run_dir), run_dir)
    old = json.loads((run_dir / "run_config.json").read_text())
    for key in keys:
        *parents, last = key.split(".")
        d = old
        for part in parents:
            d = d[part]
        del d[last]
    (run_dir / "run_config.json").write_text(json.dumps(old))


def test_a_setting_added_after_a_run_started_resumes_at_its_default(assets, tmp_path):
    from moto_rl.agents.config import check_run_config

    run_dir = tmp_path / "run"
    _run_config_without(assets, run_dir, "ppo.std_lr", "success_bonus")
    with pytest.raises(ValueError, match="another config \\(ppo: "):
        check_run_config(config(assets, run_dir, resume=True,
                                ppo=PPOConfig(frames_per_batch=16, minibatch_size=8, epochs=2, std_lr=0.01)), run_dir)
    check_run_config(config(assets, run_dir, resume=True), run_dir)


def test_a_run_started_before_reset_seed_stride_resumes_only_with_its_old_resets(assets, tmp_path):
    """A new default that changes behaviour: a run config without the key ran with stride 1, so a
    resume at the new default is refused by name, and resumes with --reset-seed-stride 1."""
    from moto_rl.agents.config import check_run_config

    run_dir = tmp_path / "run"
    _run_config_without(assets, run_dir, "reset_seed_stride")
    with pytest.raises(ValueError, match="reset_seed_stride: 1 -> 1000000"):
        check_run_config(config(assets, run_dir, resume=True), run_dir)
    check_run_config(config(assets, run_dir, resume=True, reset_seed_stride=1), run_dir)


def test_both_trainers_reset_with_the_configured_stride(assets, tmp_path, monkeypatch):
    import moto_rl.agents.sb3_baseline as sb3

    assert rl_run(config(assets, tmp_path / "a", seed=2)).env.seeded.base_seed == 2_000_000
    assert rl_run(config(assets, tmp_path / "b", seed=2, reset_seed_stride=1)).env.seeded.base_seed == 2

    class Built(Exception):
        pass

    def spy(env, seed, max_steps, **kw):
        raise Built(seed * kw["stride"])

    monkeypatch.setattr(sb3, "FrameSeededResets", spy)
    with pytest.raises(Built, match="^5$"):
        sb3.run_sb3_sac(config(assets, tmp_path / "sb3", algo="sb3-sac", reward="env", seed=5, reset_seed_stride=1))


def test_without_policy_it_cofinetunes_one_first(assets, tmp_path):
    """The headline path: no --policy -> demos -> co-fine-tuning into OUT/policy -> RL."""
    out = tmp_path / "fresh"
    report = run(config(assets, out, "ppo", frames=16, policy="", finetune_steps=3))
    assert (out / "policy" / "final" / "model.safetensors").is_file()
    assert report["frames"] == 16 and report["pre_rl_success"] is not None
    again = run(config(assets, tmp_path / "fresh2", "ppo", frames=16, policy="", finetune_steps=3))
    assert again["train"] == report["train"]  # same seed, same co-fine-tuned start, same run


def test_sb3_baseline_checkpoints_and_evaluates_on_its_cadence(tmp_path):
    out = tmp_path / "sb3"
    report = run(TrainConfig(task="reach", algo="sb3-sac", reward="env", frames=120, max_steps=20, eval_every=40,
                             ckpt_every=60, eval_episodes=1, out=str(out), progress=False,
                             sac=SACConfig(frames_per_batch=20, warmup_frames=20, batch_size=8)))
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["00000060", "00000120"]
    assert [e["frames"] for e in report["evals"]] == [0, 40, 80, 120]
    assert (out / "checkpoints" / "00000120" / "replay.npz").is_file()


def test_sb3_replay_buffer_restores_into_a_bigger_buffer():
    """Old sb3-sac checkpoints sized their buffer by --frames; a longer resume keeps every
    transition, oldest first."""
    import numpy as np

    from moto_rl.agents.sb3_baseline import BUFFER_ARRAYS, _load_buffer

    class Buf:
        def __init__(self, n):
            self.buffer_size = n
            for k in BUFFER_ARRAYS:
                setattr(self, k, np.zeros((n, 1, 2)))

    saved = {k: np.arange(4, dtype=float).reshape(4, 1, 1).repeat(2, -1) for k in BUFFER_ARRAYS}
    rb = Buf(10)
    _load_buffer(rb, saved, pos=1, full=True)  # wrapped: oldest at index 1
    assert rb.pos == 4 and not rb.full and rb.observations[:4, 0, 0].tolist() == [1, 2, 3, 0]
    rb = Buf(10)
    _load_buffer(rb, saved, pos=3, full=False)
    assert rb.pos == 3 and rb.actions[:4, 0, 0].tolist() == [0, 1, 2, 0]
    with pytest.raises(ValueError, match="buffer_size 2"):
        _load_buffer(Buf(2), saved, pos=0, full=True)


def test_resume_compares_the_prior_by_content_not_name(assets, tmp_path):
    """A copy of the same prior elsewhere resumes; a changed prior under the same name is refused."""
    import shutil

    from moto_rl.agents.config import check_run_config

    run_dir = tmp_path / "run"
    check_run_config(config(assets, run_dir), run_dir)
    recorded = json.loads((run_dir / "run_config.json").read_text())
    assert len(recorded["prior_sha256"]) == 64
    copy = tmp_path / "prior_copy"
    shutil.copytree(assets / "prior", copy)
    check_run_config(config(assets, run_dir, prior=str(copy), resume=True), run_dir)
    info = json.loads((copy / "prior.json").read_text())
    info["reward_score"] = "conditional"
    (copy / "prior.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match="another config \\(prior_sha256: '"):
        check_run_config(config(assets, run_dir, prior=str(copy), resume=True), run_dir)
    # a run config from before prior identities were recorded: compared by name, then backfilled
    legacy = tmp_path / "legacy"
    _run_config_without(assets, legacy, "prior_sha256")
    with pytest.raises(ValueError, match="prior: "):
        check_run_config(config(assets, legacy, prior=str(copy), resume=True), legacy)
    check_run_config(config(assets, legacy, resume=True), legacy)
    assert json.loads((legacy / "run_config.json").read_text())["prior_sha256"] == recorded["prior_sha256"]
    # the SB3 baseline never reads the prior
    sb3 = config(assets, tmp_path / "sb3", algo="sb3-sac", reward="env")
    check_run_config(sb3, tmp_path / "sb3")
    assert "prior_sha256" not in json.loads((tmp_path / "sb3" / "run_config.json").read_text())


def test_sac_critic_benchmark_reads_a_checkpoint(plain_runs, capsys, monkeypatch):
    """benchmarks/sac_critic.py loads a SAC checkpoint's twin Q nets and replay and reports their
    action-gradient; a PPO checkpoint is refused by name."""
    import runpy
    import sys
    from pathlib import Path

    script = str(Path(__file__).parents[2] / "benchmarks" / "sac_critic.py")
    ckpt = sorted((plain_runs["sac"][1] / "checkpoints").iterdir())[-1]
    monkeypatch.setattr(sys, "argv", ["sac_critic.py", "--checkpoint", str(ckpt), "--window", "8"])
    runpy.run_path(script, run_name="__main__")
    out = capsys.readouterr().out
    results = dict(line.split()[1:] for line in out.splitlines() if line.startswith("RESULT"))
    assert set(results) == {"q_grad_consistency", "q_grad_mean_abs"}
    assert 0 <= float(results["q_grad_consistency"]) <= 1 and np.isfinite(float(results["q_grad_mean_abs"]))
    assert "Q1 on the last 8 frames" in out and "frames 24-32" in out
    ppo_ckpt = sorted((plain_runs["ppo"][1] / "checkpoints").iterdir())[-1]
    monkeypatch.setattr(sys, "argv", ["sac_critic.py", "--checkpoint", str(ppo_ckpt)])
    with pytest.raises(SystemExit, match="not a SAC checkpoint"):
        runpy.run_path(script, run_name="__main__")


def test_train_benchmark_refuses_an_unknown_preset_before_training(monkeypatch, capsys, tmp_path):
    """benchmarks/train.py --config: a preset that does not resolve stops the benchmark at once,
    naming the presets there are, not after the co-fine-tuning and the runs before it."""
    import runpy
    import sys
    from pathlib import Path

    script = str(Path(__file__).parents[2] / "benchmarks" / "train.py")
    monkeypatch.setattr(sys, "argv", ["train.py", "--config", "train/nope", "--out", str(tmp_path / "bench")])
    with pytest.raises(SystemExit) as exc:
        runpy.run_path(script, run_name="__main__")
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "'train/nope' not found" in err and "train/sil" in err
    assert not (tmp_path / "bench").exists()


def test_train_benchmark_reports_the_return_of_the_first_and_last_batches_and_the_kl(capsys):
    """benchmarks/train.py's sampled-rollout report: per seed, the mean episode return of the first and
    the last 5 training batches within the budget, and their means over seeds as RESULT lines."""
    import runpy
    from pathlib import Path

    bench = runpy.run_path(str(Path(__file__).parents[2] / "benchmarks" / "train.py"))
    rows = [{"frames": 2000 * (i + 1), "success_rate": 0.5, "episode_return": float(i), "approx_kl": 0.1 * (i + 1)}
            for i in range(12)]
    reports = {"ppo": [{"seed": 0, "train": rows}, {"seed": 1, "train": [{**r, "episode_return": r["episode_return"] + 10}
                                                                       for r in rows]}]}
    bench["report_sampled"](reports, frames=20_000)  # rows past 20k frames (11 and 12) are left out
    out = capsys.readouterr().out
    assert "ppo seed 0: episode return, first 5 batches 2.00, last 5 7.00" in out
    assert "ppo seed 1: episode return, first 5 batches 12.00, last 5 17.00" in out
    results = dict(line.split()[1:] for line in out.splitlines() if line.startswith("RESULT"))
    assert results["ppo_moto_return_first5_batches"] == "7.000" and results["ppo_moto_return_last5_batches"] == "12.000"
    assert "ppo seed 0: approx. KL per batch, first 0.100, mean 0.550" in out  # batches 1-10: mean 0.55
    assert results["ppo_moto_kl_first_batch"] == "0.100" and results["ppo_moto_kl_mean_batch"] == "0.550"


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_imitation_lr_steps_the_imitation_term_with_its_own_adam(assets, tmp_path, algo):
    """With ``imitation_lr`` the RL loss steps at ``lr`` and the imitation term at ``imitation_lr``,
    each with its own Adam: with lr all but 0, the weights move by about imitation_lr (Adam's first
    steps move a weight by about its learning rate), not by lr as they do without it; the second
    optimizer is in the checkpoint."""
    tiny, big = 1e-12, 1e-3
    sub = dict(frames_per_batch=16, lr=tiny, critic_lr=tiny)
    ppo, sac = PPOConfig(minibatch_size=8, epochs=2, **sub), SACConfig(updates_per_batch=2, warmup_frames=16,
                                                                       batch_size=8, **sub)
    split = {"ppo": PPOConfig(minibatch_size=8, epochs=2, imitation_lr=big, **sub),
             "sac": SACConfig(updates_per_batch=2, warmup_frames=16, batch_size=8, imitation_lr=big, **sub)}
    before = MotoPolicy.from_pretrained(assets / "policy").state_dict()

    def moved(run_dir):
        after = params(run_dir)
        return max(float((after[k].float() - before[k].float()).abs().max()) for k in before if k.startswith("gpt"))

    run(config(assets, tmp_path / "one", algo, frames=16, ppo=ppo, sac=sac, bc_schedule="constant"))
    report = run(config(assets, tmp_path / "two", algo, frames=16, bc_schedule="constant",
                        **{algo: split[algo], "ppo" if algo == "sac" else "sac": ppo if algo == "sac" else sac}))
    row = report["train"][-1]
    assert np.isfinite(row["loss_imitation"]) and np.isfinite(row["grad_norm_imitation"]) and "grad_norm" in row
    assert moved(tmp_path / "one") < 1e-6
    assert 0.2 * big < moved(tmp_path / "two") < 20 * big
    ckpt = sorted((tmp_path / "two" / "checkpoints").iterdir())[-1]
    assert "imitation" in torch.load(ckpt / "state.pt", weights_only=True)["optimizers"]
    with pytest.raises(ValueError, match="imitation_lr must be >= 0"):
        PPOConfig(imitation_lr=-1.0)


def test_imitation_only_trains_at_imitation_lr_where_it_is_set(assets, tmp_path):
    cfg = config(assets, tmp_path, "sil", self_imitation_top=0.5,
                 ppo=PPOConfig(frames_per_batch=16, minibatch_size=8, epochs=2, lr=1e-5, imitation_lr=1e-3))
    groups = rl_run(cfg).algo.optimizers["actor"].param_groups
    assert [g["lr"] for g in groups] == [1e-3]
