"""Moto-GPT: the latent-motion GPT with action heads, KV-cached generation and official loading."""
from moto_rl.models.gpt.configuration import MotoGPTConfig
from moto_rl.models.gpt.generation import filter_logits, sample_next
from moto_rl.models.gpt.masks import (TokenLayout, additive_mask, build_attention_mask, causal_mask,
                                      sample_action_motion_mask)
from moto_rl.models.gpt.modeling import GreedyDecodeOutput, MotoGPT, MotoGPTOutput, masked_loss

__all__ = [
    "MotoGPT", "MotoGPTConfig", "MotoGPTOutput", "GreedyDecodeOutput", "TokenLayout",
    "build_attention_mask", "causal_mask", "additive_mask", "sample_action_motion_mask",
    "masked_loss", "filter_logits", "sample_next",
]
