"""Checkpoint weight averaging: the exact mean of the saved models, and clear errors on a mismatch."""
import pytest
import torch

from moto_rl.models.tokenizer import LatentMotionTokenizer, TokenizerConfig
from moto_rl.training.checkpoint import average_model_checkpoints, save_checkpoint
from tests.test_training.test_trainer import TINY_TOK


def tiny(seed: int, **overrides) -> LatentMotionTokenizer:
    torch.manual_seed(seed)
    return LatentMotionTokenizer(TokenizerConfig(**{**TINY_TOK, **overrides}))


def test_average_is_the_mean_of_the_checkpoints(tmp_path):
    models = [tiny(s) for s in range(3)]
    ckpts = [save_checkpoint(tmp_path / "run", 1000 * (i + 1), m, {"step": i}, keep=5) for i, m in enumerate(models)]
    out = average_model_checkpoints(ckpts, tmp_path / "avg")
    avg = LatentMotionTokenizer.from_pretrained(out)
    states = [m.state_dict() for m in models]
    checked = 0
    for name, t in avg.state_dict().items():
        if t.is_floating_point() and name in states[0]:
            want = (sum(s[name].double() for s in states) / 3).to(t.dtype)
            torch.testing.assert_close(t, want, rtol=0, atol=1e-7)
            checked += int(not torch.equal(states[0][name], states[1][name]))
    assert checked > 0  # the seeds made different weights, so the mean is not any one of them
    # one checkpoint averages to itself, exactly
    one = LatentMotionTokenizer.from_pretrained(average_model_checkpoints(ckpts[:1], tmp_path / "one"))
    for name, t in one.state_dict().items():
        torch.testing.assert_close(t, models[0].state_dict()[name], rtol=0, atol=0)


def test_average_refuses_other_models_and_empty_lists(tmp_path):
    a = save_checkpoint(tmp_path / "a", 1, tiny(0), {}, keep=1)
    b = save_checkpoint(tmp_path / "b", 1, tiny(0, mformer_num_layers=2), {}, keep=1)
    with pytest.raises(ValueError, match="config.json differs"):
        average_model_checkpoints([a, b], tmp_path / "avg")
    with pytest.raises(ValueError, match="at least one checkpoint"):
        average_model_checkpoints([], tmp_path / "avg")
    with pytest.raises(ValueError, match="no model.safetensors"):
        average_model_checkpoints([tmp_path / "missing"], tmp_path / "avg")
    assert not (tmp_path / "avg").exists()
