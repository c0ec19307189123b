"""Latent Motion Tokenizer: frame pairs -> discrete motion tokens -> reconstructed frames."""
from moto_rl.models.tokenizer.configuration import TokenizerConfig
from moto_rl.models.tokenizer.modeling import (
    FeatureOutput,
    LatentMotionTokenizer,
    TokenizerOutput,
    codebook_perplexity,
    codebook_usage,
)
from moto_rl.models.tokenizer.official import (
    config_from_official,
    load_official,
    map_official_state_dict,
    official_pixel_values,
)

__all__ = [
    "TokenizerConfig", "LatentMotionTokenizer", "TokenizerOutput", "FeatureOutput",
    "codebook_usage", "codebook_perplexity",
    "config_from_official", "load_official", "map_official_state_dict", "official_pixel_values",
]
