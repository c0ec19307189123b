"""Tests of the Latent Motion Tokenizer, its vision encoder and the official checkpoint loader."""
from __future__ import annotations

import copy
import os
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from safetensors.torch import load_file

from moto_rl.errors import InputError
from moto_rl.models.tokenizer import LatentMotionTokenizer, TokenizerConfig
from moto_rl.models.tokenizer.official import load_official_state_dict
from moto_rl.models.vision import (VisionEncoder, VisionEncoderConfig, postprocess_frames,
                                   preprocess_frames)

REFERENCE_DIR = Path(os.environ.get("MOTO_REFERENCE_DIR")
                     or Path(__file__).resolve().parents[2].parent / "shared/reference/moto_official")
TOKENIZER_REF = REFERENCE_DIR / "tokenizer"
needs_reference = pytest.mark.skipif(
    not (TOKENIZER_REF / "io.safetensors").is_file(),
    reason=f"official reference vectors not found at {TOKENIZER_REF} (set MOTO_REFERENCE_DIR)")


def tiny_config(**overrides) -> TokenizerConfig:
    base = dict(image_size=32, vision={"hidden_size": 24, "num_layers": 1},
                mformer_hidden_size=32, mformer_num_layers=1, mformer_num_heads=2,
                mformer_intermediate_size=64, decoder_hidden_size=40, decoder_num_layers=1,
                decoder_num_heads=2, decoder_intermediate_size=80, decoder_patch_size=8)
    base.update(overrides)
    return TokenizerConfig.cpu(**base)


def random_frames(b: int, s: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (b, s, s, 3), dtype=torch.uint8, generator=g)  # (B, H, W, 3)


# ------------------------------------------------------------------------------------------ shapes

def test_shapes_and_layouts():
    torch.manual_seed(0)
    cfg = tiny_config()
    model = LatentMotionTokenizer(cfg).eval()
    a, b = random_frames(3, 32, 1), random_frames(3, 32, 2)
    out = model(a, b)
    assert out.recon.shape == (3, 3, 32, 32)
    assert out.ids.shape == (3, 8) and out.ids.dtype == torch.long
    assert out.z.shape == out.z_q.shape == (3, 8, 32)
    assert out.loss.ndim == out.vq_loss.ndim == out.recon_loss.ndim == 0
    torch.testing.assert_close(out.loss, cfg.recon_loss_w * out.recon_loss + cfg.commit_loss_w * out.vq_loss)
    ids = model.tokenize(a, b)
    assert torch.equal(ids, out.ids) and int(ids.min()) >= 0 and int(ids.max()) < cfg.n_e
    # HWC numpy and CHW torch frames give the same tokens
    assert torch.equal(model.tokenize(a.numpy(), b.permute(0, 3, 1, 2)), ids)
    frames = model.decode(a, ids)
    assert frames.shape == (3, 32, 32, 3) and frames.dtype == torch.uint8
    assert model.vision.num_tokens == 1 + 16 and model.vision.feature_dim == 24
    assert model.vision(model.pixels(a)).shape == (3, 17, 24)
    usage = model.codebook_usage(ids)
    assert usage.shape == (cfg.n_e,) and int(usage.sum()) == ids.numel()
    assert 1.0 <= float(model.perplexity(ids)) <= ids.numel()


def test_pixel_round_trip():
    frames = random_frames(2, 16, 3)
    x = preprocess_frames(frames, 16, "mae")
    assert x.shape == (2, 3, 16, 16) and x.dtype == torch.float32
    assert torch.equal(postprocess_frames(x, "mae"), frames)
    assert torch.equal(postprocess_frames(preprocess_frames(frames, 16, "half"), "half"), frames)


def test_straight_through_gradient_reaches_encoder():
    torch.manual_seed(0)
    # unit_init_motion_path=False: the CPU default zero-initialises where motion enters the
    # decoder, which (by design) sends no gradient upstream on the very first step
    model = LatentMotionTokenizer(tiny_config(commit_loss_w=0.0, unit_init_motion_path=False,
                                              vq_warmup_steps=0)).train()
    out = model(random_frames(2, 32, 4), random_frames(2, 32, 5))
    out.loss.backward()  # recon loss only: the encoder learns through the straight-through path
    for name in ("vision.conv.stem.weight", "m_former.queries", "m_former.in_proj.weight", "down.2.weight"):
        grad = model.get_parameter(name).grad
        assert grad is not None and grad.abs().sum() > 0, name
    assert model.quantizer.embedding.weight.grad is None or model.quantizer.embedding.weight.grad.abs().sum() == 0


def test_rotation_trick_keeps_codes_and_rotates_the_gradient():
    from moto_rl.models.tokenizer.quantizer import rotate_to

    torch.manual_seed(0)
    z = torch.randn(6, 32, requires_grad=True)
    q = torch.randn(6, 32)
    out = rotate_to(z, q)
    assert torch.allclose(out, q, atol=1e-5)  # forward value: the code itself
    g = torch.randn(6, 32)
    (out * g).sum().backward()
    assert not torch.allclose(z.grad, g, atol=1e-3)  # straight-through would pass g unchanged
    # the gradient is g rotated back (R^T g) and scaled by |q| / |z|: its norm is scaled only
    ratio = q.norm(dim=1) / z.detach().norm(dim=1)
    assert torch.allclose(z.grad.norm(dim=1), g.norm(dim=1) * ratio, rtol=1e-4)
    # a code already in z's direction: a pure scaling
    z2 = torch.randn(3, 8, requires_grad=True)
    q2 = 2.0 * z2.detach()
    rotate_to(z2, q2).sum().backward()
    assert torch.allclose(z2.grad, torch.full_like(z2, 2.0), atol=1e-5)
    model = LatentMotionTokenizer(tiny_config(vq_gradient="rotation", vq_warmup_steps=0)).train()
    model(random_frames(2, 32, 4), random_frames(2, 32, 5)).loss.backward()
    assert model.get_parameter("down.2.weight").grad.abs().sum() > 0


def test_param_groups_decay_only_matrices():
    model = LatentMotionTokenizer(tiny_config())
    decay, no_decay = model.param_groups(0.1)
    assert all(p.ndim >= 2 for p in decay["params"]) and all(p.ndim < 2 for p in no_decay["params"])
    assert decay["weight_decay"] == 0.1 and no_decay["weight_decay"] == 0.0
    assert len(decay["params"]) + len(no_decay["params"]) == len(list(model.parameters()))


# ---------------------------------------------------------------------------------------- parity

@needs_reference
def test_parity_with_official_vectors():
    torch.manual_seed(0)
    model = LatentMotionTokenizer.from_official(TOKENIZER_REF)
    yml = yaml.safe_load((TOKENIZER_REF / "config.yaml").read_text())
    cfg = model.config
    assert cfg.mformer_hidden_size == yml["m_former"]["config"]["hidden_size"]
    assert cfg.decoder_hidden_size == yml["decoder"]["config"]["hidden_size"]
    assert cfg.vision.hidden_size == yml["m_former"]["config"]["input_hidden_size"]
    assert cfg.vision.kind == "precomputed" and cfg.legacy_token_type and cfg.legacy_vq_loss
    io = load_file(str(TOKENIZER_REF / "io.safetensors"))
    with torch.no_grad():
        feats = model.forward_features(io["in_cond_hidden_states"], io["in_target_hidden_states"],
                                       io["in_cond_pixel_values"])
    ours = {
        "out_m_former_last_hidden_state": feats.mformer_hidden,
        "out_latent_motion_tokens_down": feats.z,
        "out_vq_distances": feats.distances,
        "out_indices": feats.ids,
        "out_quant": feats.z_q,
        "out_commit_loss": feats.vq_loss,
        "out_latent_motion_tokens_up": feats.motion,
        "out_recons_pixel_values": feats.recon,
    }
    outputs = sorted(k for k in io if k.startswith("out_"))
    assert outputs == sorted(ours), f"reference outputs without a check: {set(outputs) ^ set(ours)}"
    for name in outputs:
        ref, got = io[name], ours[name]
        assert got.shape == ref.shape, name
        if ref.dtype.is_floating_point:
            torch.testing.assert_close(got, ref, atol=1e-4, rtol=1e-4, msg=lambda m: f"{name}: {m}")
        else:
            assert torch.equal(got, ref), name
    # the official pixel normalisation, on the stored raw frames (CHW uint8)
    px = preprocess_frames(io["in_cond_pixel_values_uint8"], cfg.image_size, "mae")
    torch.testing.assert_close(px, io["in_cond_pixel_values"], atol=1e-6, rtol=1e-6)
    # public entry points agree: tokenize (features in) and decode from codebook rows
    ids = model.tokenize(io["in_cond_hidden_states"], io["in_target_hidden_states"])
    assert torch.equal(ids, io["out_indices"])
    recon = model.decode_pixels(io["in_cond_pixel_values"], ids)
    torch.testing.assert_close(recon, io["out_recons_pixel_values"], atol=1e-4, rtol=1e-4)


@needs_reference
def test_official_state_dict_errors_name_the_key():
    model = LatentMotionTokenizer.from_official(TOKENIZER_REF)
    state = torch.load(TOKENIZER_REF / "pytorch_model.bin", map_location="cpu", weights_only=True)
    key = "m_former.encoder.layer.1.attention.attention.key.weight"

    missing = dict(state)
    del missing[key]
    with pytest.raises(ValueError, match="missing keys") as err:
        load_official_state_dict(model, missing)
    assert key in str(err.value) and "m_former.blocks.1.attn.k.weight" in str(err.value)
    assert isinstance(err.value, InputError)  # the wrapped mismatch stays bad input: one CLI error line

    extra = dict(state, **{"m_former.embeddings.bogus": torch.zeros(3)})
    with pytest.raises(ValueError, match=r"unexpected keys.*m_former\.embeddings\.bogus"):
        load_official_state_dict(model, extra)

    bad = dict(state)
    bad["vq_down_resampler.0.weight"] = torch.zeros(5, 7)
    with pytest.raises(ValueError, match=r"down\.0\.weight: checkpoint \(5, 7\)") as err:
        load_official_state_dict(model, bad)
    assert "vq_down_resampler.0.weight" in str(err.value)

    # the frozen encoders are ignored
    load_official_state_dict(model, dict(state, **{"image_encoder.w": torch.zeros(1),
                                                   "loss_fn_lpips.w": torch.zeros(1)}))


@needs_reference
def test_official_config_targets_are_checked(tmp_path):
    yml = yaml.safe_load((TOKENIZER_REF / "config.yaml").read_text())
    yml["vector_quantizer"]["_target_"] = "somewhere.EMAQuantizer"
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(yml))
    (tmp_path / "pytorch_model.bin").write_bytes((TOKENIZER_REF / "pytorch_model.bin").read_bytes())
    with pytest.raises(ValueError, match="vector_quantizer._target_"):
        LatentMotionTokenizer.from_official(tmp_path)


# ------------------------------------------------------------------------------------ save / load

def _assert_state_equal(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=lambda m: f"{k}: {m}")


def test_save_pretrained_round_trip_is_exact(tmp_path):
    torch.manual_seed(0)
    model = LatentMotionTokenizer(tiny_config(dead_code_restart=True)).train()
    a, b = random_frames(2, 32, 6), random_frames(2, 32, 7)
    model(a, b).loss.backward()  # fills the usage counters
    model.eval()
    loaded = LatentMotionTokenizer.from_pretrained(model.save_pretrained(tmp_path / "ckpt"))
    assert loaded.config == model.config and not loaded.training
    _assert_state_equal(model.state_dict(), loaded.state_dict())
    with torch.no_grad():
        o1, o2 = model(a, b), loaded(a, b)
    for x, y in zip(o1, o2):
        torch.testing.assert_close(x, y, rtol=0, atol=0)


@needs_reference
def test_official_model_round_trip(tmp_path):
    model = LatentMotionTokenizer.from_official(TOKENIZER_REF)
    loaded = LatentMotionTokenizer.from_pretrained(model.save_pretrained(tmp_path / "ckpt"))
    _assert_state_equal(model.state_dict(), loaded.state_dict())


# ------------------------------------------------------------------------------------- bad inputs

def test_bad_inputs_raise_clear_errors():
    model = LatentMotionTokenizer(tiny_config()).eval()
    good = random_frames(2, 32, 8)
    with pytest.raises(ValueError, match="frames_t must be uint8.*float32"):
        model.tokenize(good.float(), good)
    with pytest.raises(ValueError, match="uint8.*float64"):
        model.tokenize(good, good.numpy().astype(np.float64))
    with pytest.raises(ValueError, match=r"frames_t_dt have shape \(2, 48, 48, 3\).*expected H = W = 32"):
        model.tokenize(good, random_frames(2, 48, 9))
    with pytest.raises(ValueError, match="3 colour channels.*4"):
        model.tokenize(torch.zeros(2, 32, 32, 4, dtype=torch.uint8), good)
    with pytest.raises(ValueError, match="4 dims"):
        model.tokenize(good[0], good)
    with pytest.raises(ValueError, match=r"ids must lie in \[0, 128\)"):
        model.decode(good, torch.full((2, 8), 128))
    with pytest.raises(ValueError, match="ids must be integer"):
        model.decode(good, torch.zeros(2, 7, dtype=torch.long))


@pytest.mark.parametrize("bad, match", [
    (dict(quantizer="lfq"), "quantizer"),
    (dict(quantizer="fsq", fsq_levels=(8, 4)), "fsq_levels"),
    (dict(mformer_num_heads=3), "mformer_hidden_size"),
    (dict(decoder_patch_size=5), "decoder_patch_size"),
    (dict(vision={"kind": "mae"}), "mae_path"),
    (dict(vision={"image_size": 48}), "vision.image_size"),
    (dict(n_e=0), "n_e"),
    (dict(vq_gradient="gumbel"), "vq_gradient must be one of \\('ste', 'rotation'\\), got 'gumbel'"),
])
def test_config_validation(bad, match):
    with pytest.raises(ValueError, match=match):
        tiny_config(**bad)


# -------------------------------------------------------------------------------- training bits

def test_tiny_optimisation_lowers_loss():
    torch.manual_seed(0)
    model = LatentMotionTokenizer(tiny_config()).train()
    a, b = random_frames(8, 32, 10), random_frames(8, 32, 11)
    opt = torch.optim.AdamW(model.param_groups(1e-4), lr=2e-3)
    losses = []
    for _ in range(30):
        out = model(a, b)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(out.loss.item())
    assert losses[-1] < 0.9 * losses[0], losses


def test_fsq_ids_in_range_and_decodable():
    torch.manual_seed(0)
    cfg = tiny_config(quantizer="fsq", fsq_levels=(8, 4, 4), dead_code_restart=False, unit_init_motion_path=False)
    model = LatentMotionTokenizer(cfg).train()
    a, b = random_frames(4, 32, 12), random_frames(4, 32, 13)
    out = model(a, b)
    assert out.ids.dtype == torch.long and int(out.ids.min()) >= 0 and int(out.ids.max()) < 128
    out.loss.backward()
    assert model.quantizer.proj_in.weight.grad.abs().sum() > 0
    # every code decodes and the lookup agrees with the forward quantisation
    all_ids = torch.arange(128)
    assert model.quantizer.lookup(all_ids.view(16, 8)).shape == (16, 8, 32)
    torch.testing.assert_close(model.quantizer.lookup(out.ids), out.z_q)
    model.eval()
    assert model.decode(a, out.ids).shape == (4, 32, 32, 3)


def test_dead_code_restart_changes_unused_codes():
    torch.manual_seed(0)
    model = LatentMotionTokenizer(tiny_config(dead_code_restart=True, dead_code_threshold=1.0)).train()
    out = model(random_frames(4, 32, 14), random_frames(4, 32, 15))
    used = model.quantizer.usage > 0
    assert int(model.quantizer.usage.sum()) == out.ids.numel() and (~used).any()
    before = model.quantizer.embedding.weight.detach().clone()
    n = model.restart_dead_codes(out.z, generator=torch.Generator().manual_seed(0))
    after = model.quantizer.embedding.weight.detach()
    assert n == int((~used).sum())
    assert (after[~used] != before[~used]).any(dim=1).all()
    assert torch.equal(after[used], before[used])
    assert int(model.quantizer.usage.sum()) == 0
    with pytest.raises(ValueError, match="dead_code_restart"):
        LatentMotionTokenizer(tiny_config(dead_code_restart=False)).restart_dead_codes(out.z)


# ---------------------------------------------------------------------------------- MAE encoder

def test_mae_encoder_is_deterministic_and_not_saved(tmp_path):
    transformers = pytest.importorskip("transformers")
    torch.manual_seed(0)
    mae_cfg = transformers.ViTMAEConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                                        intermediate_size=32, image_size=32, patch_size=8, mask_ratio=0.75)
    transformers.ViTMAEModel(mae_cfg).save_pretrained(tmp_path / "mae")
    vcfg = VisionEncoderConfig(kind="mae", image_size=32, patch_size=8, hidden_size=16,
                               mae_path=str(tmp_path / "mae"))
    enc = VisionEncoder(vcfg).train()
    x = preprocess_frames(random_frames(2, 32, 16), 32)
    f1, f2 = enc(x), enc(x)
    assert f1.shape == (2, 17, 16) and torch.equal(f1, f2)  # identity order, no random shuffle
    assert not any(p.requires_grad for p in enc.parameters()) and not enc.mae.mae.training
    model = LatentMotionTokenizer(tiny_config(vision=vcfg))
    path = model.save_pretrained(tmp_path / "ckpt")
    saved = load_file(str(path / "model.safetensors"))
    assert saved and not any(k.startswith("vision.") for k in saved)
    loaded = LatentMotionTokenizer.from_pretrained(path)
    _assert_state_equal(copy.deepcopy(model.state_dict()), loaded.state_dict())


def test_vq_loss_weightings_same_value_different_gradients():
    from moto_rl.models.tokenizer.quantizer import VectorQuantizer

    torch.manual_seed(0)
    legacy, standard = VectorQuantizer(16, 4, 0.25, legacy_loss=True), VectorQuantizer(16, 4, 0.25, legacy_loss=False)
    standard.load_state_dict(legacy.state_dict())
    z1 = torch.randn(2, 3, 4, requires_grad=True)
    z2 = z1.detach().clone().requires_grad_(True)
    l1, l2 = legacy(z1).loss, standard(z2).loss
    torch.testing.assert_close(l1, l2)
    l1.backward()
    l2.backward()
    torch.testing.assert_close(z1.grad, 4 * z2.grad)  # commit term weight 1 vs beta
