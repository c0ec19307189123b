"""MotoPolicy: action head shapes, mask rules, Gaussian actor, loading from a prior, bad inputs."""
import numpy as np
import pytest
import torch

from moto_rl.policy import MotoPolicy, PolicyConfig
from tests.tiny_prior import SIZE, tiny_prior

TEXT = "open the drawer"


@pytest.fixture(scope="module")
def prior():
    return tiny_prior(dt=2, steps=3)


@pytest.fixture()
def policy(prior):
    torch.manual_seed(0)
    return MotoPolicy.from_prior(prior, act_dim=4, tasks={"drawer-open": TEXT}).eval()


def frames(b=2, seed=0):
    return np.random.default_rng(seed).integers(0, 255, (b, SIZE, SIZE, 3), dtype=np.uint8)


def test_from_prior_keeps_the_trunk_and_adds_heads(prior, policy):
    own, src = policy.gpt.state_dict(), prior.gpt.state_dict()
    trunk = [k for k in src if not k.startswith(("text_encoder.", "frozen_vision"))]
    assert trunk and all(torch.equal(own[k], src[k]) for k in trunk)
    assert "arm_head.weight" in own and "arm_head.weight" not in src
    c = policy.config
    assert (c.dt, c.chunk_size, c.act_dim, c.image_size) == (2, 2, 4, SIZE)
    assert c.gpt.gripper_loss == "smooth_l1" and c.gpt.act_pred


def test_action_shapes_and_distribution(policy):
    chunk = policy.act_chunk(frames(3), [TEXT] * 3)
    assert chunk.shape == (3, 2, 4) and chunk.abs().max() <= 1.0
    dist = policy.distribution(frames(3), [TEXT] * 3)
    a = dist.rsample()
    assert a.shape == (3, 4)
    logp, ent = dist.log_prob(a).sum(-1), dist.entropy().sum(-1)
    assert logp.shape == ent.shape == (3,) and torch.isfinite(logp).all()
    logp.sum().backward()
    assert policy.log_std.grad is not None and policy.gpt.arm_head.weight.grad is not None
    gen = policy.act_chunk(frames(3), [TEXT] * 3, mode="generate")
    assert gen.shape == (3, 2, 4)


def test_readout_ignores_motion_tokens_and_generate_reads_them(policy):
    f = frames(2)
    lang, mask = policy.lang_features([TEXT] * 2)
    ids_a = torch.zeros(2, 1, 8, dtype=torch.long)
    ids_b = torch.full((2, 1, 8), 5, dtype=torch.long)
    kw = dict(first_frames=f, lang_features=lang, lang_mask=mask)
    # mask probability 1: action queries never see the motion tokens
    out_a = policy.gpt(**kw, latent_motion_ids=ids_a, mask_probability=1.0)
    out_b = policy.gpt(**kw, latent_motion_ids=ids_b, mask_probability=1.0)
    assert torch.allclose(out_a.arm_action_preds, out_b.arm_action_preds, atol=1e-6)
    # mask probability 0: they do
    out_a = policy.gpt(**kw, latent_motion_ids=ids_a, mask_probability=0.0)
    out_b = policy.gpt(**kw, latent_motion_ids=ids_b, mask_probability=0.0)
    assert not torch.allclose(out_a.arm_action_preds, out_b.arm_action_preds, atol=1e-6)
    # predict_actions without ids == the masked pass
    arm, _ = policy.gpt.predict_actions(**kw, steps=1)
    assert torch.allclose(arm, policy.gpt(**kw, latent_motion_ids=ids_b, mask_probability=1.0).arm_action_preds,
                          atol=1e-5)


def test_losses_present_and_finite(policy):
    b, t, c = 2, 2, 2
    lang, mask = policy.lang_features([TEXT] * b)
    out = policy.gpt(first_frames=frames(b), lang_features=lang, lang_mask=mask,
                     latent_motion_ids=torch.randint(0, 128, (b, t, 8)),
                     actions=torch.rand(b, t, c, 4) * 2 - 1, action_mask=torch.ones(b, t, c))
    for v in (out.loss, out.loss_motion, out.loss_arm, out.loss_gripper):
        assert v is not None and torch.isfinite(v)
    assert out.arm_action_preds.shape == (b, t, c, 3) and out.gripper_action_preds.shape == (b, t, c, 1)


def test_save_load_round_trip(policy, tmp_path):
    with torch.no_grad():
        policy.log_std.fill_(-0.5)
    policy.save_pretrained(tmp_path / "p")
    again = MotoPolicy.from_pretrained(tmp_path / "p").eval()
    f = frames(2)
    assert torch.equal(policy.act_chunk(f, [TEXT] * 2), again.act_chunk(f, [TEXT] * 2))
    assert torch.equal(again.log_std, policy.log_std) and again.config.tasks == {"drawer-open": TEXT}


def test_no_motion_ablation_has_no_motion_tokens():
    p = MotoPolicy.scratch(act_dim=4, dt=2, motion=False, seed=0, image_size=SIZE, gpt=dict(
        n_layer=1, n_head=2, n_embd=32, sequence_length=2, img_feat_dim=32, patch_feat_dim=32,
        vision=dict(image_size=SIZE, patch_size=8, hidden_size=32, num_layers=1)))
    assert not hasattr(p.gpt, "embed_motion") and not p.config.gpt.latent_motion_pred
    assert p.act_chunk(frames(1), [TEXT]).shape == (1, 2, 4)
    with pytest.raises(ValueError, match="generate"):
        p.act_chunk(frames(1), [TEXT], mode="generate")


def test_bad_inputs(policy):
    with pytest.raises(ValueError, match="uint8"):
        policy.act_chunk(frames(1).astype(np.float32), [TEXT])
    with pytest.raises(ValueError, match=rf"\(B, {SIZE}, {SIZE}, 3\)"):
        policy.act_chunk(np.zeros((1, 16, 16, 3), np.uint8), [TEXT])
    with pytest.raises(ValueError, match="2 instructions for 1 frames"):
        policy.act_chunk(frames(1), [TEXT, TEXT])
    with pytest.raises(ValueError, match="unknown mode 'dream'"):
        policy.act_chunk(frames(1), [TEXT], mode="dream")
    with pytest.raises(ValueError, match="act_pred"):
        PolicyConfig(gpt=dict(act_pred=False))
    with pytest.raises(ValueError, match="execute_steps"):
        PolicyConfig(execute_steps=99)
