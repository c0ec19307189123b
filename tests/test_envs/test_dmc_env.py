import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import moto_rl.envs as E


def test_cheetah_pixels_and_state():
    env = E.make("cheetah-run", image_size=48)
    obs, info = env.reset(seed=1)
    assert obs["pixels"].shape == (48, 48, 3) and obs["pixels"].dtype == np.uint8
    assert obs["state"].shape == (17,)
    obs2, _ = env.reset(seed=1)
    np.testing.assert_array_equal(obs["state"], obs2["state"])
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert isinstance(r, float) and "success" not in info
    check_env(env, skip_render_check=True)
    env.close()


def test_cup_catch_domain_alias_and_torchrl():
    from torchrl.envs.utils import check_env_specs

    env = E.make("cup-catch", image_size=32, max_episode_steps=5)
    check_env_specs(E.to_torchrl(env))


def test_bad_camera():
    with pytest.raises(ValueError, match="camera 9 out of range"):
        E.make("cartpole-swingup", camera=9)
