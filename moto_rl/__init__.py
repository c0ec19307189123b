"""moto_rl: Moto's latent motion tokens as a reward model, trajectory ranker, simulator and policy."""
__version__ = "0.1.0"


def rank(*args, **kwargs):
    """See :func:`moto_rl.ranking.rank` (imported lazily: it loads torch and the models)."""
    from moto_rl.ranking import rank as _rank

    return _rank(*args, **kwargs)


def from_pretrained(name_or_path: str = "moto-metaworld", **kwargs):
    """Load a Moto prior (tokenizer + Moto-GPT); ``"moto-metaworld"`` ships with the package."""
    from moto_rl.prior import MotoPrior

    return MotoPrior.from_pretrained(name_or_path, **kwargs)
