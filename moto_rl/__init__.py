"""moto_rl: Moto's latent motion tokens as a reward model, trajectory ranker, simulator and policy."""
__version__ = "0.1.0"
