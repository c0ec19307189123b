"""A tiny randomly initialised prior for fast tests of everything built on a prior."""
from pathlib import Path

import torch

from moto_rl.models.gpt import MotoGPT, MotoGPTConfig
from moto_rl.models.tokenizer import LatentMotionTokenizer, TokenizerConfig
from moto_rl.models.vision import VisionEncoderConfig
from moto_rl.prior import MotoPrior, PriorInfo

SIZE = 32


def tiny_prior(dt: int = 2, steps: int = 3, act_pred: bool = False, seed: int = 0) -> MotoPrior:
    torch.manual_seed(seed)
    vision = dict(image_size=SIZE, patch_size=8, hidden_size=32, num_layers=1)
    tok = LatentMotionTokenizer(TokenizerConfig.cpu(
        image_size=SIZE, vision=dict(vision), mformer_hidden_size=32, mformer_num_layers=1,
        mformer_intermediate_size=64, decoder_hidden_size=32, decoder_num_layers=1,
        decoder_intermediate_size=64)).eval()
    gpt = MotoGPT(MotoGPTConfig(n_layer=1, n_head=2, n_embd=32, sequence_length=steps, act_pred=act_pred,
                                img_feat_dim=32, patch_feat_dim=32, act_dim=4, chunk_size=dt,
                                vision=VisionEncoderConfig(**vision))).eval()
    info = PriorInfo(dt=dt, image_size=SIZE, camera="corner",
                     instructions={"drawer-open": "open the drawer", "reach": "reach the goal position"},
                     task_stats={"reach": {"mean": -4.8, "std": 0.1}})
    return MotoPrior(tok, gpt, info).eval()


def save_tiny_prior(path: Path, **kw) -> Path:
    return tiny_prior(**kw).save_pretrained(path)
