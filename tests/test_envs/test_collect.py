"""Collection: the real Meta-World expert, crash-and-resume, and bad inputs."""
import numpy as np
import pytest

from moto_rl.data import read_episode
from moto_rl.data.dataset import load_episodes
from moto_rl.envs import collect as C


def cfg(tmp_path, **kw):
    base = dict(task="reach", episodes=2, policy="expert", out=str(tmp_path), max_steps=24,
                frame_step=4, image_size=32, progress=False)
    base.update(kw)
    return C.CollectConfig(**base)


def test_collect_writes_episodes(tmp_path):
    counts = C.run(cfg(tmp_path, policy="expert,random"))
    assert counts == {"written": 4, "skipped": 0}
    ep = read_episode(tmp_path / "reach" / "expert" / "000001.npz")
    assert ep.meta["seed"] == 1 and ep.meta["instruction"] == "reach the goal position"
    assert ep.frames.shape[1:] == (32, 32, 3)
    assert list(ep.frame_index[:3]) == [0, 4, 8]
    # The same seed gives the same start for every policy (ranking groups share initial states).
    rnd = read_episode(tmp_path / "reach" / "random" / "000001.npz")
    np.testing.assert_array_equal(ep.states[0], rnd.states[0])


def test_crash_and_resume(tmp_path, monkeypatch):
    real_write = C.write_episode
    calls = {"n": 0}

    def crashing_write(path, ep):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt("simulated crash")
        return real_write(path, ep)

    monkeypatch.setattr(C, "write_episode", crashing_write)
    with pytest.raises(KeyboardInterrupt):
        C.run(cfg(tmp_path, episodes=3))
    monkeypatch.setattr(C, "write_episode", real_write)
    assert len(list(tmp_path.rglob("*.npz"))) == 1 and not list(tmp_path.rglob("*.tmp"))
    # Corrupt the surviving file too: the rerun must re-record it.
    f = tmp_path / "reach" / "expert" / "000000.npz"
    f.write_bytes(b"garbage")
    counts = C.run(cfg(tmp_path, episodes=3))
    assert counts == {"written": 3, "skipped": 0}
    assert C.run(cfg(tmp_path, episodes=3)) == {"written": 0, "skipped": 3}
    assert len(load_episodes(tmp_path, strict=True)) == 3


def test_dmc_collect(tmp_path):
    C.run(cfg(tmp_path, task="cartpole-swingup", policy="noisy-random", episodes=1, max_steps=8))
    ep = read_episode(tmp_path / "cartpole-swingup" / "noisy-random" / "000000.npz")
    assert ep.length == 8 and not ep.success


def test_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="not available for cheetah-run"):
        C.run(cfg(tmp_path, task="cheetah-run", policy="expert"))
    with pytest.raises(ValueError, match="unknown policy 'smart'"):
        cfg(tmp_path, policy="smart")
    with pytest.raises(ValueError, match="unknown task"):
        C.run(cfg(tmp_path, task="drawer-opn"))


def test_stopped_expert_acts_then_holds_still():
    """The ``stopped`` policy is the expert for ``stop_at`` steps, then a still hand that keeps the
    expert's last grip; a reset starts it over."""
    from moto_rl.envs import get_task
    from moto_rl.envs.policies import make_policy

    spec = get_task("drawer-open")
    lo, hi = -np.ones(4, np.float32), np.ones(4, np.float32)
    expert, stopped = make_policy("expert", spec, lo, hi), make_policy("stopped", spec, lo, hi, stop_at=3)
    states = np.random.default_rng(0).uniform(-0.3, 0.3, size=(6, 39))
    for _ in range(2):
        stopped.reset(1)
        acts = np.stack([stopped(s) for s in states])
        want = np.stack([expert(s) for s in states[:3]])
        np.testing.assert_array_equal(acts[:3], want)
        assert np.any(acts[:3, :3] != 0)
        np.testing.assert_array_equal(acts[3:, :3], 0.0)
        np.testing.assert_array_equal(acts[3:, 3], want[-1, 3])
    with pytest.raises(ValueError, match="stop_at must be >= 0"):
        make_policy("stopped", spec, lo, hi, stop_at=-1)
