"""The shipped default prior: loads offline, matches its checksums, prefers expert motion."""
import numpy as np
import pytest

from moto_rl.prior import ASSETS, PRIOR_FILE, MotoPrior

SHIPPED = ASSETS / "moto-metaworld"
pytestmark = pytest.mark.skipif(not (SHIPPED / PRIOR_FILE).is_file(),
                                reason="moto-metaworld is not in this checkout's moto_rl/assets yet")


def test_loads_offline_and_checksums_match(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    prior = MotoPrior.from_pretrained("moto-metaworld")  # verifies every recorded SHA-256
    assert set(prior.info.checksums) == {"tokenizer/model.safetensors", "gpt/model.safetensors"}
    assert len(prior.info.heldout_tasks) >= 5
    size = sum(p.stat().st_size for p in SHIPPED.rglob("*") if p.is_file())
    assert size <= 30 * 2**20, size


def test_scores_expert_above_random():
    import moto_rl
    import moto_rl.envs as E
    from moto_rl.envs.policies import make_policy

    prior = MotoPrior.from_pretrained("moto-metaworld")
    env = E.make("drawer-open", image_size=prior.info.image_size, camera=prior.info.camera)
    spec = E.get_task("drawer-open")
    trajs = {}
    for name in ("expert", "random"):
        for seed in (900_001, 900_002):
            pol = make_policy(name, spec, env.action_space.low, env.action_space.high)
            pol.reset(seed)
            obs, _ = env.reset(seed=seed)
            frames = [obs["pixels"]]
            for _ in range(96):
                obs, *_ = env.step(pol(obs["state"]))
                frames.append(obs["pixels"])
            trajs[(name, seed)] = np.stack(frames)
    scores = moto_rl.rank(list(trajs.values()), task="drawer-open")
    s = dict(zip(trajs, scores))
    for seed in (900_001, 900_002):
        assert s[("expert", seed)] > s[("random", seed)]
