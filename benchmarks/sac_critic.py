"""Which way does a SAC run's critic push the actor? The twin Q nets' action-gradient on the replay.

SAC's actor loss is ``alpha * log pi - min Q(s, a)``, so the actor's mean moves along dQ/da. This
reads one checkpoint of a ``moto-rl train --algo sac`` run (its twin Q nets and replay buffer,
loaded safely: ``weights_only`` and memory-mapped tensors) and prints, on the buffer's last
``--window`` frames, each Q net's mean and mean absolute dQ/da per action dimension, and over
the whole buffer the mean action and reward per window of frames (how the actor moved).

The headline is the gradient's *consistency*, ``|mean dQ/da| / mean |dQ/da|`` per dimension,
averaged over dimensions and both nets: 0 when the push changes sign from state to state (noise
that averages out), 1 when every state is pushed the same way (a drift the imitation term,
whose pull vanishes near the demos' actions, cannot hold on the states RL visits).

    python benchmarks/sac_critic.py --checkpoint runs/train/checkpoints/00004000 [--window 1000]

Ends with ``RESULT q_grad_consistency <x>`` and ``RESULT q_grad_mean_abs <x>`` (mean over
dimensions and nets of |mean dQ/da|).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from moto_rl.agents.modules import make_qvalue
from moto_rl.training.checkpoint import load_state

Q_PREFIX = "qvalue_network_params."


def twin_q_nets(state: dict, state_dim: int, act_dim: int) -> list[torch.nn.Module]:
    """The checkpoint's twin Q nets (SACLoss stacks their weights on a leading dim of 2)."""
    stacked = {k[len(Q_PREFIX):]: v for k, v in state["modules"]["loss"].items() if k.startswith(Q_PREFIX)}
    if not stacked:
        raise ValueError("this checkpoint has no SAC critics: is it a --algo sac run?")
    nets = []
    for i in range(next(iter(stacked.values())).shape[0]):
        q = make_qvalue(state_dim, act_dim)
        q.load_state_dict({k: v[i] for k, v in stacked.items()}, strict=True)
        nets.append(q.eval())
    return nets


def fmt(t: torch.Tensor, digits: int) -> str:
    return "[" + ", ".join(f"{float(v):+.{digits}f}" for v in t) + "]"


def action_gradient(q: torch.nn.Module, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """dQ/da (N, A) at the buffer's own (state, action) pairs."""
    a = action.clone().requires_grad_(True)
    q(TensorDict({"observation": obs, "action": a}, [len(obs)]))["state_action_value"].sum().backward()
    return a.grad


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a SAC run's checkpoint folder (RUN/checkpoints/<frames>)")
    ap.add_argument("--window", type=int, default=1000, help="frames per window")
    args = ap.parse_args()
    ckpt = Path(args.checkpoint)
    if not (ckpt / "state.pt").is_file() or not (ckpt / "replay").is_dir():
        raise SystemExit(f"{ckpt} is not a SAC checkpoint folder (state.pt and replay/ expected)")
    state = load_state(ckpt)
    frames = int(state["frames"])
    meta = json.loads((ckpt / "replay" / "storage" / "meta.json").read_text())
    buffer = ReplayBuffer(storage=LazyTensorStorage(int(meta["shape"][0])))
    buffer.loads(str(ckpt / "replay"))
    data = buffer.storage[:len(buffer)]
    obs, action, reward = data["observation"], data["action"], data["next", "reward"].reshape(-1)
    print(f"{ckpt}: {frames} frames, {len(buffer)} in the replay buffer")
    for e in json.loads(state["evals"]):
        print(f"  eval at {e['frames']}: success {e['success_rate']:.2f}")
    for s in range(0, len(buffer), args.window):
        a = action[s:s + args.window]
        print(f"  frames {s}-{s + len(a)}: mean action {fmt(a.mean(0), 2)}, "
              f"mean reward {float(reward[s:s + args.window].mean()):.4f}")
    last = slice(max(0, len(buffer) - args.window), len(buffer))
    consistency, mean_abs = [], []
    for i, q in enumerate(twin_q_nets(state, obs.shape[-1], action.shape[-1])):
        g = action_gradient(q, obs[last], action[last])
        mean, absmean = g.mean(0), g.abs().mean(0)
        consistency.append((mean.abs() / absmean.clamp_min(1e-12)).mean().item())
        mean_abs.append(mean.abs().mean().item())
        print(f"  Q{i} on the last {g.shape[0]} frames: mean dQ/da {fmt(mean, 3)}, "
              f"mean |dQ/da| {fmt(absmean, 3)}")
    print(f"RESULT q_grad_consistency {np.mean(consistency):.3f}")
    print(f"RESULT q_grad_mean_abs {np.mean(mean_abs):.4f}")


if __name__ == "__main__":
    main()
