"""The co-fine-tuned Moto policy: Moto-GPT with action queries, as a deterministic or Gaussian actor."""
from moto_rl.policy.config import ACTION_MODES, PolicyConfig
from moto_rl.policy.demos import DemoClips
from moto_rl.policy.model import MotoPolicy

__all__ = ["ACTION_MODES", "DemoClips", "MotoPolicy", "PolicyConfig"]
