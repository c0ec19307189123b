"""Real Meta-World smoke tests (one env per module: construction and the first frame cost ~1 s)."""
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import moto_rl.envs as E


@pytest.fixture(scope="module")
def env():
    e = E.make("drawer-open", image_size=64, max_episode_steps=30)
    yield e
    e.close()


def test_observation_layout(env):
    obs, info = env.reset(seed=3)
    assert obs["pixels"].shape == (64, 64, 3) and obs["pixels"].dtype == np.uint8
    assert obs["state"].shape == (39,) and obs["state"].dtype == np.float32
    assert env.observation_space.contains(obs)
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert isinstance(info["success"], (bool, np.bool_)) and not info["success"]
    assert env.observation_space.contains(obs)  # the goal-bounds bug is fixed


def test_reset_with_seed_is_reproducible(env):
    a, _ = env.reset(seed=5)
    env.step(env.action_space.sample())
    b, _ = env.reset(seed=6)
    c, _ = env.reset(seed=5)
    np.testing.assert_array_equal(a["state"], c["state"])
    np.testing.assert_array_equal(a["pixels"], c["pixels"])
    assert not np.array_equal(a["state"], b["state"])


def test_frames_are_upright(env):
    # The table (brown) is in the lower half of an upright corner view, the grey wall on top.
    obs, _ = env.reset(seed=0)
    img = obs["pixels"].astype(float)
    top, bottom = img[:16].mean(axis=(0, 1)), img[-24:].mean(axis=(0, 1))
    assert abs(top[0] - top[2]) < 20          # grey-ish wall on top
    assert bottom[0] - bottom[2] > 5          # reddish-brown table/robot base below


def test_truncates_at_limit(env):
    env.reset(seed=0)
    for t in range(30):
        *_, trunc, _ = env.step(np.zeros(4, np.float32))
    assert trunc


def test_gymnasium_checker(env):
    check_env(env, skip_render_check=True)


def test_state_mode_renders():
    e = E.make("reach", obs_mode="state", image_size=32)
    obs, _ = e.reset(seed=0)
    assert obs.shape == (39,)
    assert e.render().shape == (32, 32, 3)
    check_env(e, skip_render_check=True)
    e.close()


def test_torchrl_check_env_specs():
    from torchrl.envs.utils import check_env_specs

    e = E.to_torchrl(E.make("drawer-open", max_episode_steps=10))
    check_env_specs(e)
    td = e.rollout(3)
    assert td["next", "success"].dtype.is_floating_point is False


def test_vector_env():
    venv = E.make_vec("reach", num_envs=2, seed=10, image_size=32, max_episode_steps=10)
    obs, _ = venv.step(venv.action_space.sample())[:2]
    assert obs["pixels"].shape == (2, 32, 32, 3)
    venv.close()


def test_bad_arguments():
    with pytest.raises(ValueError, match="camera"):
        E.make("reach", camera="nope")
    with pytest.raises(ValueError, match="obs_mode"):
        E.make("reach", obs_mode="rgb")
    with pytest.raises(ValueError, match="image_size"):
        E.make("reach", image_size=3)
    with pytest.raises(ValueError, match="num_envs"):
        E.make_vec("reach", num_envs=0)


def test_closing_one_env_leaves_the_others_frames_intact():
    """Regression: closing an env (an evaluation env, say) used to leave the other envs rendering
    black frames, because their GL context was no longer current."""
    import moto_rl.envs as E

    a = E.make("reach", image_size=32)
    first = a.reset(seed=0)[0]["pixels"]
    b = E.make("reach", image_size=32)
    b.reset(seed=0)
    b.close()
    again = a.reset(seed=0)[0]["pixels"]
    a.close()
    assert first.sum() > 0 and (again == first).all()
