import dataclasses

import numpy as np
import pytest
import torch

from moto_rl.models.gpt import MotoGPT
from moto_rl.prior import MotoPrior
from tests.tiny_prior import SIZE, tiny_prior


def test_float16_storage_halves_files_and_loads_as_float32(tmp_path):
    prior = tiny_prior()
    prior.save_pretrained(tmp_path / "p32")
    prior.save_pretrained(tmp_path / "p16", dtype=torch.float16)
    s32 = (tmp_path / "p32" / "gpt" / "model.safetensors").stat().st_size
    s16 = (tmp_path / "p16" / "gpt" / "model.safetensors").stat().st_size
    assert s16 < 0.6 * s32
    back = MotoPrior.from_pretrained(tmp_path / "p16")
    assert next(back.gpt.parameters()).dtype == torch.float32
    f = np.random.default_rng(0).integers(0, 256, (2, SIZE, SIZE, 3), dtype=np.uint8)
    ids = torch.randint(0, 128, (2, 3, 8))
    a = prior.token_log_probs(f, ids, ["open the drawer"] * 2)
    b = back.token_log_probs(f, ids, ["open the drawer"] * 2)
    torch.testing.assert_close(a, b, atol=0.05, rtol=0.0)


def test_gpt_with_another_codebook_is_rejected():
    prior = tiny_prior()
    gpt = MotoGPT(dataclasses.replace(prior.gpt.config, codebook_size=64))
    with pytest.raises(ValueError, match="64 motion codes but the tokenizer has 128"):
        MotoPrior(prior.tokenizer, gpt, prior.info)
