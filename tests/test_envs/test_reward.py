"""MotoReward: formula, state, vector twin, drop-in for SB3 and torchrl, bad inputs."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import moto_rl.envs as E
from tests.tiny_prior import SIZE, tiny_prior


@pytest.fixture(scope="module")
def prior():
    return tiny_prior(dt=2, steps=3)


def make(**kw):
    return E.make("reach", image_size=SIZE, max_episode_steps=kw.pop("max_episode_steps", 12), **kw)


def test_reward_every_dt_steps_with_raw_in_info(prior):
    env = E.MotoReward(make(), model=prior, normalize="none")
    env.reset(seed=0)
    rewards, raws = [], []
    for t in range(6):
        _, r, _, _, info = env.step(np.zeros(4, np.float32))
        rewards.append(r)
        raws.append(info.get("moto_log_prob"))
    assert [x is None for x in raws] == [True, False] * 3
    assert all(rewards[i] == 0.0 for i in (0, 2, 4))
    np.testing.assert_allclose([rewards[i] for i in (1, 3, 5)], [raws[i] for i in (1, 3, 5)])
    assert all(-np.log(128) * 3 < x < 0 for x in raws if x is not None)


def test_episode_rewards_are_its_ranking_curve(prior):
    """Default windows ("chunked") are the ranker's: an episode's raw rewards are the per-pair
    log-likelihood curve moto_rl.rank's scorer computes from the same frames."""
    from moto_rl.ranking import score_trajectories

    env = E.MotoReward(make(), model=prior, normalize="none", score="conditional")
    obs, _ = env.reset(seed=3)
    frames, raws = [obs["pixels"]], []
    rng = np.random.default_rng(0)
    for _ in range(12):  # 6 pairs at dt = 2: two windows of 3
        obs, _, _, _, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        frames.append(obs["pixels"])
        if "moto_log_prob" in info:
            raws.append(info["moto_log_prob"])
    curve = score_trajectories([np.stack(frames)], instruction=env.instruction, model=prior)[0]
    np.testing.assert_allclose(raws, curve.conditional, atol=1e-5)


def test_reset_clears_state_and_is_deterministic(prior):
    env = E.MotoReward(make(), model=prior, normalize="none")
    runs = []
    for _ in range(2):
        env.reset(seed=3)
        runs.append([env.step(np.full(4, 0.5, np.float32))[1] for _ in range(6)])
    assert runs[0] == runs[1]


def test_mixing_weights_and_success_bonus(prior):
    base = E.MotoReward(make(), model=prior, normalize="none")
    mixed = E.MotoReward(make(), model=prior, normalize="none", moto_weight=2.0, env_weight=0.5, success_bonus=10.0)
    raw_env = make()
    for e in (base, mixed, raw_env):
        e.reset(seed=1)
    for _ in range(4):
        a = np.full(4, 0.3, np.float32)
        _, rb, *_ = base.step(a)
        _, rm, _, _, info = mixed.step(a)
        _, re, *_ = raw_env.step(a)
        assert rm == pytest.approx(2.0 * rb + 0.5 * re + 10.0 * float(info["success"]))


def test_running_normalisation_and_lagged_spread(prior):
    env = E.MotoReward(make(), model=prior, normalize="running", spread="lagged")
    env.reset(seed=0)
    rs = [env.step(np.zeros(4, np.float32))[1] for _ in range(8)]
    assert env.stats.count == 4
    # lagged: pair n's reward is paid over the dt=2 steps after it
    assert rs[0] == rs[1] == 0.0 and rs[2] == rs[3]


def test_task_normalisation_needs_stats(prior):
    env = E.MotoReward(make(), model=prior, normalize="task")
    env.reset(seed=0)
    env.step(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="needs stats for task 'drawer-open'"):
        E.MotoReward(E.make("drawer-open", image_size=SIZE), model=prior, normalize="task")


def test_nan_log_prob_is_counted_not_passed(prior, monkeypatch):
    env = E.MotoReward(make(), model=prior, normalize="running")
    env.reset(seed=0)
    monkeypatch.setattr(env.streams, "step", lambda *a, **k: np.array([np.nan]))
    _, r, _, _, info = env.step(np.zeros(4, np.float32))
    _, r, _, _, info = env.step(np.zeros(4, np.float32))
    assert r == 0.0 and env.nonfinite_count == 1 and np.isnan(info["moto_log_prob"])


def test_state_observation_env_uses_render(prior):
    env = E.MotoReward(E.make("reach", image_size=SIZE, obs_mode="state", max_episode_steps=12), model=prior)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(4, np.float32))
    _, _, _, _, info = env.step(np.zeros(4, np.float32))
    assert "moto_log_prob" in info


def test_bad_inputs(prior):
    with pytest.raises(ValueError, match=r"uint8 \(32, 32, 3\)"):
        E.MotoReward(E.make("reach", image_size=48), model=prior).reset(seed=0)

    class NoPixels(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (3,))
        action_space = gym.spaces.Box(-1, 1, (1,))

        def reset(self, *, seed=None, options=None):
            return np.zeros(3, np.float32), {}

        def render(self):
            return None

    with pytest.raises(ValueError, match="needs pixel observations"):
        E.MotoReward(NoPixels(), model=prior, instruction="move").reset()
    with pytest.raises(ValueError, match="needs an instruction"):
        E.MotoReward(NoPixels(), model=prior)
    with pytest.raises(ValueError, match="unknown normalize"):
        E.MotoReward(make(), model=prior, normalize="zscore")


def test_vector_twin_gives_the_same_rewards(prior):
    n, steps = 3, 14  # crosses an episode end (12 steps) to exercise autoreset
    singles = [E.MotoReward(make(), model=prior, normalize="none") for _ in range(n)]
    for i, s in enumerate(singles):
        s.reset(seed=10 + i)
    venv = E.MotoRewardVector(E.make_vec("reach", n, seed=10, image_size=SIZE, max_episode_steps=12),
                              model=prior, normalize="none")
    venv.reset(seed=[10 + i for i in range(n)])
    rng = np.random.default_rng(0)
    for t in range(steps):
        actions = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        _, vr, vterm, vtrunc, _ = venv.step(actions)
        if t < 12:
            sr = [s.step(actions[i])[1] for i, s in enumerate(singles)]
            np.testing.assert_allclose(vr, sr, rtol=1e-5, atol=1e-6)
        else:  # step 12 is the autoreset step: no Moto reward, fresh history
            assert t > 12 or np.all(vr == 0.0)


def test_gymnasium_and_sb3_checkers_and_sb3_training(prior):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = E.MotoReward(make(max_episode_steps=16), model=prior)
    check_env(env, skip_render_check=True)
    sb3_check(E.MotoReward(make(max_episode_steps=16), model=prior), warn=False)
    # reward from pixels, agent on the state: the usual set-up with a pixel reward model
    agent_env = gym.wrappers.FilterObservation(env, ["state"])
    model = PPO("MultiInputPolicy", agent_env, n_steps=32, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=64)
    assert model.num_timesteps == 64


def test_torchrl_gymwrapper_accepts_it(prior):
    from torchrl.envs.utils import check_env_specs

    env = E.to_torchrl(E.MotoReward(make(max_episode_steps=8), model=prior))
    check_env_specs(env)


def _raw_and_rewards(env, seed=4, steps=12):
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    raws, rewards = [], []
    for _ in range(steps):
        _, r, _, _, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        if "moto_log_prob" in info:
            raws.append(info["moto_log_prob"])
            rewards.append(r)
    return np.array(raws), np.array(rewards)


def test_cap_limits_each_pair_to_its_reference_level(prior):
    env = E.MotoReward(make(), model=prior, normalize="none")
    raws, rewards = _raw_and_rewards(env)  # 6 pairs
    np.testing.assert_allclose(rewards, raws)
    cap = raws[:4] - np.array([0.5, -0.5, 0.5, -0.5])  # below, above, below, above the raw value
    env.set_cap(cap)
    raws_c, rewards_c = _raw_and_rewards(env)
    np.testing.assert_allclose(raws_c, raws)  # info keeps the uncapped value
    want = np.minimum(raws, np.concatenate([cap, [cap[-1]] * 2]))  # pairs past the cap's end: its last level
    np.testing.assert_allclose(rewards_c, want)
    assert (rewards_c < raws - 0.1).sum() >= 2  # it does cap
    env.set_cap(None)
    np.testing.assert_allclose(_raw_and_rewards(env)[1], raws)


def test_reference_cap_from_the_same_episode_changes_nothing_and_vector_twin_agrees(prior):
    env = E.MotoReward(make(), model=prior, normalize="none")
    obs, _ = env.reset(seed=5)
    frames = [obs["pixels"]]
    for _ in range(12):
        obs, *_ = env.step(np.full(4, 0.3, np.float32))
        frames.append(obs["pixels"])
    cap = env.reference_scores([np.stack(frames)])
    assert cap.shape == (6,)
    env.set_cap(cap - 0.2)
    env.reset(seed=5)
    capped = [env.step(np.full(4, 0.3, np.float32))[1] for _ in range(12)]
    np.testing.assert_allclose(capped[1::2], cap - 0.2, atol=1e-6)
    venv = E.MotoRewardVector(E.make_vec("reach", 2, seed=5, image_size=SIZE, max_episode_steps=12),
                              model=prior, normalize="none")
    venv.set_cap(cap - 0.2)
    venv.reset(seed=[5, 5])
    vec = [venv.step(np.full((2, 4), 0.3, np.float32))[1] for _ in range(12)]
    np.testing.assert_allclose(np.array(vec)[:, 0], capped, atol=1e-6)


@pytest.mark.parametrize("cap,message", [([], "non-empty 1-D"), ([[0.1, 0.2]], "non-empty 1-D"),
                                         ([0.1, float("nan")], "1 non-finite")])
def test_bad_caps_are_refused(prior, cap, message):
    env = E.MotoReward(make(), model=prior)
    with pytest.raises(ValueError, match=message):
        env.set_cap(cap)


def test_pay_from_zeroes_the_earlier_pairs_and_keeps_them_out_of_the_statistics(prior):
    """set_pay_from(m): pairs 1..m-1 pay 0 (their raw value still in info); pair m on pays as
    before; the running statistics see only the paid pairs; the vector twin agrees."""
    env = E.MotoReward(make(), model=prior, normalize="none")
    raws, rewards = _raw_and_rewards(env)  # 6 pairs
    env.set_pay_from(4)
    raws_p, rewards_p = _raw_and_rewards(env)
    np.testing.assert_allclose(raws_p, raws)
    np.testing.assert_allclose(rewards_p, np.concatenate([[0, 0, 0], raws[3:]]))
    running = E.MotoReward(make(), model=prior)
    running.set_pay_from(4)
    _raw_and_rewards(running)
    assert running.stats.count == 3
    np.testing.assert_allclose(running.stats.mean, raws[3:].mean())
    venv = E.MotoRewardVector(E.make_vec("reach", 2, seed=0, image_size=SIZE, max_episode_steps=12),
                              model=prior, normalize="none")
    venv.set_pay_from(4)
    venv.reset(seed=[0, 0])
    vec = np.array([venv.step(np.zeros((2, 4), np.float32))[1] for _ in range(12)])
    env.reset(seed=0)
    single = [env.step(np.zeros(4, np.float32))[1] for _ in range(12)]
    np.testing.assert_allclose(vec[:, 0], single, atol=1e-6)
    assert np.count_nonzero(vec[:, 0]) == 3
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="pay_from must be a pair number >= 1"):
            env.set_pay_from(bad)
