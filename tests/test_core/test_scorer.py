"""MotionScorer: the contrast score equals its definition computed term by term."""
import numpy as np
import torch

from moto_rl.reward import MotionScorer
from tests.tiny_prior import SIZE, tiny_prior


def test_contrast_score_matches_separate_passes():
    prior = tiny_prior(dt=2, steps=3)
    prior.info.contrast_weight = 0.7
    rng = np.random.default_rng(0)
    ctx = rng.integers(0, 255, (2, SIZE, SIZE, 3), dtype=np.uint8)
    ids = [torch.randint(0, 128, (2, 8)), torch.randint(0, 128, (3, 8))]
    got = MotionScorer(prior, mode="conditional", score="contrast").score(ctx, ids, ["open the drawer"] * 2)
    want = []
    for b, x in enumerate(ids):
        lp_c = prior.gpt.log_prob(ctx[b:b + 1], ["open the drawer"], x[None])[0, -1].mean().item()
        lp_u = prior.gpt.log_prob(ctx[b:b + 1], [""], x[None])[0, -1].mean().item()
        want.append(lp_c + 0.7 * (lp_c - lp_u))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
