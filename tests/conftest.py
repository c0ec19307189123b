"""Shared fixtures. Keep torch to one thread: the suite runs on 2 cores beside other work."""
import os

os.environ.setdefault("WANDB_MODE", "disabled")

import torch  # noqa: E402

torch.set_num_threads(1)
