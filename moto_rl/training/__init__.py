"""One training loop for every model in moto_rl (tokenizer, Moto-GPT, policy co-fine-tuning)."""
from moto_rl.training.trainer import OptimConfig, Trainer, TrainerConfig, TrainTask

__all__ = ["OptimConfig", "Trainer", "TrainerConfig", "TrainTask"]
