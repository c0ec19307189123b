import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from moto_rl.imagination import ImaginedEnv, imagine, transfer
from tests.tiny_prior import SIZE, save_tiny_prior, tiny_prior


@pytest.fixture(scope="module")
def prior():
    return tiny_prior(dt=2, steps=3)


def frames(n, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n, SIZE, SIZE, 3), dtype=np.uint8)


def test_imagine_longer_than_the_window(prior):
    out, ids = imagine(prior, frames(1)[0], "open the drawer", steps=7, seed=1)
    assert out.shape == (8, SIZE, SIZE, 3) and out.dtype == np.uint8 and ids.shape == (7, 8)
    again, ids2 = imagine(prior, frames(1)[0], "open the drawer", steps=7, seed=1)
    np.testing.assert_array_equal(out, again)


def test_transfer_replays_demo_tokens(prior):
    demo = frames(9, seed=2)  # env-rate, dt=2 -> 5 key frames -> 4 pairs
    out, ids = transfer(prior, demo, frames(1, seed=3)[0])
    assert out.shape == (5, SIZE, SIZE, 3)
    np.testing.assert_array_equal(ids.numpy(), prior.motion_ids(demo[::2]).numpy())
    with pytest.raises(ValueError, match="at least 3 frames"):
        transfer(prior, demo[:2], demo[0])


def test_imagined_env_passes_checker(prior):
    env = ImaginedEnv(prior, frames(3), "open the drawer", max_steps=5)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    total = 0
    for _ in range(5):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert r < 0 and obs.shape == (SIZE, SIZE, 3)
        total += 1
    assert trunc and total == 5
    with pytest.raises(ValueError, match="uint8"):
        ImaginedEnv(prior, frames(1).astype(np.float32), "x")


def test_imagine_cli_writes_gif(tmp_path):
    from moto_rl.cli import main

    path = save_tiny_prior(tmp_path / "prior")
    gif = tmp_path / "r.gif"
    assert main(["imagine", "--task", "reach", "--steps", "4", "--out", str(gif), "--model", str(path)]) == 0
    assert gif.stat().st_size > 500
    demo = tmp_path / "demo.npy"
    np.save(demo, frames(9))
    assert main(["imagine", "--task", "reach", "--from-video", str(demo), "--out", str(gif), "--model", str(path)]) == 0
