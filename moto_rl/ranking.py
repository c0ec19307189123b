"""Score and rank trajectories by how plausible Moto finds their motion for an instruction.

A trajectory is a uint8 frame array (T, H, W, 3) recorded at the env's step rate (every env step)
with the pixel env's default settings, or an :class:`~moto_rl.data.Episode`. Its key frames are
taken every ``dt`` env steps; each consecutive pair becomes 8 motion tokens; Moto-GPT scores the
tokens in windows of ``sequence_length`` pairs, each window conditioned on its own first frame.

Scores (per-token log-probabilities averaged over all tokens of the trajectory):

* ``"conditional"``: ``mean log p(tokens | first frame, instruction)``;
* ``"unconditional"``: the same with the empty instruction (Moto-GPT is trained with instruction
  dropout, so it knows both);
* ``"contrast"``: ``conditional + w * (conditional - unconditional)`` with ``w`` the prior's
  ``contrast_weight``: plausible motion that the instruction explains better than "any motion";
* ``"pmi"``: ``conditional - unconditional`` alone (pointwise mutual information of motion and
  instruction): how much the instruction explains the motion, whatever its plausibility;
* ``"posterior"``: ``log p(instruction | motion)`` among the prior's task instructions, i.e.
  ``L_instr - logsumexp_k L_k`` with ``L`` the trajectory's summed token log-likelihood under each
  instruction (a Bayes classifier over tasks; one Moto-GPT pass per task instruction, so about 25x
  the cost of the others). Best on the training tasks, worse than ``pmi`` on unseen ones
  (``benchmarks/RESULTS.md``).

Higher is more plausible. The default is the prior's ``score`` (see the README for why).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from moto_rl.data.format import Episode
from moto_rl.errors import InputError
from moto_rl.prior import MotoPrior

SCORES = ("conditional", "unconditional", "contrast", "pmi", "posterior")
_PRIORS: dict[str, MotoPrior] = {}


def get_prior(model: str | MotoPrior = "moto-metaworld") -> MotoPrior:
    if isinstance(model, MotoPrior):
        return model
    if model not in _PRIORS:
        _PRIORS[model] = MotoPrior.from_pretrained(model)
    return _PRIORS[model]


@dataclass
class TrajectoryScore:
    score: float
    conditional: np.ndarray    # (S,) per frame pair: mean log-prob of its 8 tokens, with instruction
    unconditional: np.ndarray  # (S,) the same without instruction
    steps: np.ndarray          # (S,) env step of the second frame of each pair


def key_frames(traj: np.ndarray | Episode, prior: MotoPrior) -> tuple[np.ndarray, np.ndarray]:
    """Frames every ``dt`` env steps, and their env step indices."""
    if isinstance(traj, Episode):
        step = int(traj.meta.get("frame_step", 1))
        if prior.dt % step:
            raise InputError(f"episode stored every {step} env steps cannot give this prior's dt={prior.dt}")
        k = prior.dt // step
        frames = prior.check_frames(traj.frames, "episode frames")
        return frames[::k], traj.frame_index[::k].astype(np.int64)
    frames = prior.check_frames(traj, "trajectory")
    return frames[::prior.dt], np.arange(0, len(frames), prior.dt)


def chunked_windows(n_pairs: int, window: int) -> list[tuple[int, int]]:
    """The windows a trajectory of ``n_pairs`` pairs is scored in, here and in MotoReward's
    ``"chunked"`` context, as 0-based pair ranges ``[lo, hi)``: ``(0, W), (W, 2W), ...``, the last
    one cut at ``n_pairs``; none when there are no pairs. Pair ``p`` (0-based) covers env steps
    ``p * dt .. (p + 1) * dt``."""
    return [(lo, min(lo + window, n_pairs)) for lo in range(0, n_pairs, window)]


@torch.no_grad()
def pair_log_likelihoods(trajectories: Sequence[np.ndarray | Episode], instructions: Sequence[str],
                         model: str | MotoPrior = "moto-metaworld", batch_size: int = 64
                         ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per frame pair, the mean log-prob of its 8 tokens under each instruction.

    Returns, per trajectory, ``(lls, steps)``: ``lls`` (len(instructions), S) and ``steps`` (S,) the
    env step of each pair's second frame. Windows of ``sequence_length`` pairs, each conditioned on
    its own first frame (the windows ``MotoReward`` uses by default).
    """
    prior = get_prior(model)
    if not len(trajectories):
        raise ValueError("no trajectories to score")
    T = prior.steps
    windows = []  # (first frame, ids (T, 8), mask (T,))
    per_traj = []
    for i, traj in enumerate(trajectories):
        frames, steps = key_frames(traj, prior)
        if len(frames) < 2:
            raise InputError(f"trajectory {i} has {len(frames)} key frame(s) at dt={prior.dt}: it needs at "
                             f"least {prior.dt + 1} env-rate frames")
        ids = prior.motion_ids(frames)  # (S, 8)
        per_traj.append((len(ids), steps[1:]))
        for w, hi in chunked_windows(len(ids), T):
            chunk = ids[w:hi]
            n = len(chunk)
            pad = torch.zeros((T, chunk.shape[1]), dtype=torch.long, device=chunk.device)
            pad[:n] = chunk
            mask = torch.zeros(T)
            mask[:n] = 1
            windows.append((frames[w], pad, mask))
    gpt = prior.gpt
    lp: list[list[torch.Tensor]] = [[] for _ in instructions]
    for s in range(0, len(windows), batch_size):
        part = windows[s:s + batch_size]
        feats = gpt.encode_frames(np.stack([w[0] for w in part]))  # encoded once for every instruction
        ids = torch.stack([w[1] for w in part])
        mask = torch.stack([w[2] for w in part]).to(prior.device)
        for k, text in enumerate(instructions):
            lp[k].append(gpt.log_prob(vision_features=feats, instructions=[text] * len(part),
                                      latent_motion_ids=ids, latent_mask=mask).mean(-1).cpu())
    per_instr = [torch.cat(x).numpy() for x in lp]  # (W, T) each
    out, wi = [], 0
    for n, steps in per_traj:
        nw = len(chunked_windows(n, T))
        out.append((np.stack([x[wi:wi + nw].reshape(-1)[:n] for x in per_instr]), steps))
        wi += nw
    return out


def score_trajectories(trajectories: Sequence[np.ndarray | Episode], instruction: str | None = None,
                       task: str | None = None, model: str | MotoPrior = "moto-metaworld",
                       score: str | None = None, batch_size: int = 64) -> list[TrajectoryScore]:
    prior = get_prior(model)
    score = score or prior.info.score
    if score not in SCORES:
        raise ValueError(f"unknown score {score!r}; allowed: {list(SCORES)}")
    instr = prior.instruction(task, instruction)
    texts = scoring_texts(prior, instr, posterior=score == "posterior")
    results = []
    for i, (lls, steps) in enumerate(pair_log_likelihoods(trajectories, texts, prior, batch_size)):
        if not np.all(np.isfinite(lls)):
            raise FloatingPointError(f"non-finite log-probability in trajectory {i}")
        c, u = lls[0], lls[1]
        if score == "posterior":
            score_value = instruction_posterior(lls, prior.gpt.config.per_latent_motion_len)
        else:
            score_value = float(combine_scores(c.mean(), u.mean(), score, prior.info.contrast_weight))
        results.append(TrajectoryScore(score_value, c, u, steps))
    return results


def scoring_texts(prior: MotoPrior, instr: str, posterior: bool = False) -> list[str]:
    """The instructions to score under: [instr, ""] and, for the ``posterior`` score, every other task
    instruction the prior knows (the alternatives of the Bayes classifier)."""
    texts = [instr, ""]
    if posterior:
        texts += sorted(set(prior.info.instructions.values()) - {instr})
        if len(texts) < 3:
            raise ValueError("score 'posterior' needs other task instructions to compare with; this prior "
                             "knows none besides the given one")
    return texts


def instruction_posterior(lls: np.ndarray, tokens_per_pair: int) -> float:
    """``lls`` (K + 2, S): per-pair mean token log-likelihoods under [instruction, "", K others] ->
    log p(instruction | motion) among the K + 1 instructions (uniform prior over them)."""
    total = tokens_per_pair * np.concatenate([lls[:1], lls[2:]]).sum(-1)  # summed log-lik per instruction
    return float(total[0] - np.logaddexp.reduce(total))


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """How well a score ranks one class over another: P(a random ``pos`` scores above a random
    ``neg``), ties counting half; nan when either is empty."""
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    diff = np.asarray(pos)[:, None] - np.asarray(neg)[None, :]
    return float((diff > 0).mean() + 0.5 * (diff == 0).mean())


def combine_scores(cond, uncond, score: str, w: float):
    """The score from conditional and unconditional log-likelihoods (numbers or arrays, elementwise);
    ``w`` is the prior's ``contrast_weight``. Shared by the ranker and MotoReward's scorer."""
    if score == "conditional":
        return cond
    if score == "unconditional":
        return uncond
    if score == "pmi":
        return cond - uncond
    return cond + w * (cond - uncond)


def rank(trajectories: Sequence[np.ndarray | Episode], instruction: str | None = None,
         task: str | None = None, model: str | MotoPrior = "moto-metaworld",
         score: str | None = None) -> np.ndarray:
    """Scores (higher = more plausible for the instruction), one per trajectory, in input order.

    ``np.argsort(-scores)`` sorts best first. The instruction comes from ``task`` when not given.

    Example::

        scores = moto_rl.rank([expert_frames, random_frames], task="drawer-open")
    """
    return np.array([r.score for r in score_trajectories(trajectories, instruction, task, model, score)])
