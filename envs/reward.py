"""``MotoReward``: a Gymnasium wrapper whose reward is Moto's likelihood of the motion just made.

Reward at env step t (``dt`` = the prior's frame step, 8 for ``moto-metaworld``)::

    r_t = moto_weight * norm(cap_n(raw_n)) * [t completes pair n]  +  env_weight * r_env_t
          + success_bonus * info["success"]

``raw_n`` is defined in :mod:`moto_rl.reward`: the mean log-likelihood of pair n's 8 tokens,
conditioned on the instruction, the window's context key frame and the window's earlier pairs;
windows of at most ``sequence_length`` pairs, ``context="chunked"`` (default: consecutive
windows, the ones :func:`moto_rl.rank` uses, KV-cached) or ``"sliding"`` (the last W pairs). With ``spread="last"``
(default) the Moto term is paid at the step that completes the pair, 0 at the other ``dt - 1``
steps; ``spread="lagged"`` pays ``norm(raw_n) / dt`` at each of the ``dt`` steps after it.
``norm`` is ``"running"`` (running mean/std of raw values, kept across episodes), ``"task"``
(per-task statistics stored with the prior) or ``"none"``. Only complete ``dt`` intervals are
scored. A NaN or inf log-likelihood is never passed on: it is counted
(``wrapper.nonfinite_count``), logged, and its Moto term is 0 (the neutral normalised value).
``info["moto_log_prob"]`` carries ``raw_n`` on the steps that score a pair.

``cap_n`` is the identity unless :meth:`set_cap` gave per-position levels ``c``: then
``cap_n(raw) = min(raw, c[min(n, len(c)) - 1])``, so no pair earns more than the reference
(demonstrations, :meth:`reference_scores`) earned at that point of their episodes. A guard against
reward hacking: motion the prior likes *more* than the demonstrations' buys nothing, so the return
can only grow where the policy's motion falls short of the demonstrations'.

:meth:`set_pay_from` ``(m)`` makes the pairs numbered below ``m`` pay 0: they are still scored
(they are the context of the later pairs in their window, and ``info["moto_log_prob"]`` carries
their raw value) but stay out of the reward and of its running statistics. ``moto-rl train
--reward-span last`` uses it to pay only the episode's last window, where a fixed-length
episode shows whether the task got done.
"""
from __future__ import annotations

import logging
from typing import Any

import gymnasium as gym
import numpy as np

from moto_rl.prior import MotoPrior
from moto_rl.ranking import get_prior
from moto_rl.reward import MotionScorer, RunningStats, cap_scores

logger = logging.getLogger(__name__)
NORMS = ("running", "task", "none")
SPREADS = ("last", "lagged")


class _History:
    """Step counter and lagged reward of one env since its reset (key frames and windows live in
    the scorer's :class:`~moto_rl.reward.EpisodeStreams`)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self.pending = 0.0  # lagged reward still to pay
        self.pending_steps = 0


class _MotoRewardCore:
    """What the single-env and the vector wrapper share: options, scorer, normalisation."""

    def _setup(self, model: str | MotoPrior, instruction: str | None, task: str | None, mode: str,
               score: str | None, window: int | None, context: str, normalize: str, moto_weight: float,
               env_weight: float, success_bonus: float, spread: str, clip: float, n_envs: int) -> None:
        if normalize not in NORMS:
            raise ValueError(f"unknown normalize {normalize!r}; allowed: {list(NORMS)}")
        if spread not in SPREADS:
            raise ValueError(f"unknown spread {spread!r}; allowed: {list(SPREADS)}")
        self.prior = get_prior(model)
        self.scorer = MotionScorer(self.prior, mode=mode, score=score, window=window, context=context)
        self.task = task
        try:
            self.instruction = self.prior.instruction(task, instruction)
        except ValueError as exc:
            raise ValueError(f"MotoReward needs an instruction: {exc}") from None
        if normalize == "task":
            if task not in self.prior.info.task_stats:
                raise ValueError(f"normalize='task' needs stats for task {task!r}; this prior has them for "
                                 f"{sorted(self.prior.info.task_stats)}: use normalize='running'")
        self.normalize, self.spread, self.clip = normalize, spread, clip
        self.moto_weight, self.env_weight, self.success_bonus = moto_weight, env_weight, success_bonus
        self.stats = RunningStats()
        self.nonfinite_count = 0
        self.dt = self.prior.dt
        self.streams = self.scorer.streams(n_envs, self.instruction)
        self.cap: np.ndarray | None = None
        self.pay_from = 1
        size = self.prior.info.image_size
        self._frame_shape = (size, size, 3)

    def _check_frame(self, frame: Any, where: str) -> np.ndarray:
        if frame is None:
            raise ValueError(f"{where} gave no frame: MotoReward needs pixel observations ('pixels' in a Dict "
                             f"observation, or a uint8 image observation) or an env with render_mode='rgb_array'")
        arr = np.asarray(frame)
        if arr.dtype != np.uint8 or arr.shape != self._frame_shape:
            raise ValueError(f"{where} gave frames of {arr.dtype} {arr.shape}; this prior needs uint8 "
                             f"{self._frame_shape} (make the env with image_size={self._frame_shape[0]}, "
                             f"camera={self.prior.info.camera!r})")
        return arr

    def reference_scores(self, episodes) -> np.ndarray:
        """Per pair position, the mean raw value this reward's scorer gives the reference episodes
        (``Episode`` objects or uint8 (T, H, W, 3) arrays of every env step); see
        :meth:`moto_rl.reward.MotionScorer.reference_scores`."""
        return self.scorer.reference_scores(episodes, self.instruction)

    def set_cap(self, cap) -> None:
        """Cap pair ``n``'s raw value at ``cap[n - 1]`` (the last entry for later pairs); ``None``
        removes the cap. See the module docstring."""
        if cap is None:
            self.cap = None
            return
        arr = np.asarray(cap, dtype=np.float64)
        if arr.ndim != 1 or len(arr) == 0 or not np.all(np.isfinite(arr)):
            raise ValueError(f"cap must be a non-empty 1-D array of finite values (one per pair position), "
                             f"got shape {arr.shape} with {int((~np.isfinite(arr)).sum())} non-finite value(s)")
        self.cap = arr

    def set_pay_from(self, pair: int) -> None:
        """Pairs numbered below ``pair`` (1 = an episode's first pair) pay 0; 1 pays them all. See
        the module docstring."""
        if isinstance(pair, bool) or not isinstance(pair, (int, np.integer)) or pair < 1:
            raise ValueError(f"pay_from must be a pair number >= 1 (1 = every pair pays), got {pair!r}")
        self.pay_from = int(pair)

    def _capped(self, raw: np.ndarray, pair_numbers: list[int]) -> np.ndarray:
        """raw (k,) of pairs numbered ``pair_numbers`` (1 = an episode's first pair) -> capped."""
        return raw if self.cap is None else cap_scores(raw, pair_numbers, self.cap)  # NaN: _normalise counts it

    def _terms(self, raw: np.ndarray, pair_numbers: list[int]) -> np.ndarray:
        """raw (k,) of pairs numbered ``pair_numbers`` -> their Moto terms: capped and normalised,
        0 for the pairs before ``pay_from`` (which stay out of the running statistics)."""
        numbers = np.asarray(pair_numbers)
        paid = numbers >= self.pay_from
        out = np.zeros(len(raw), dtype=np.float64)
        if paid.any():
            out[paid] = self._normalise(self._capped(raw[paid], numbers[paid]))
        return out

    def _normalise(self, raw: np.ndarray) -> np.ndarray:
        """raw (B,) -> normalised Moto terms (B,); non-finite values are counted and become 0."""
        finite = np.isfinite(raw)
        if not finite.all():
            self.nonfinite_count += int((~finite).sum())
            logger.warning("MotoReward: %d non-finite log-likelihood(s) replaced by the neutral reward 0 "
                           "(total %d)", int((~finite).sum()), self.nonfinite_count)
        out = np.zeros_like(raw, dtype=np.float64)
        if self.normalize == "none":
            out[finite] = raw[finite]
        elif self.normalize == "task":
            st = self.prior.info.task_stats[self.task]
            out[finite] = (raw[finite] - st["mean"]) / max(st["std"], 1e-6)
        else:
            self.stats.update(raw[finite])
            out[finite] = (raw[finite] - self.stats.mean) / max(self.stats.std, 1e-6)
        if self.clip and self.normalize != "none":
            out = np.clip(out, -self.clip, self.clip)
        return out

    def _score(self, envs: list[int], frames: list[np.ndarray]) -> np.ndarray:
        """Score the pair each listed env's new key frame completes -> raw log-likelihoods (k,)."""
        return self.streams.step(envs, frames)

    def _moto_term(self, hist: _History, scored: float | None) -> float:
        """The Moto part of this step's reward for one env, after ``spread``."""
        if self.spread == "last":
            return 0.0 if scored is None else scored
        pay = 0.0
        if hist.pending_steps > 0:
            pay = hist.pending
            hist.pending_steps -= 1
        if scored is not None:
            hist.pending, hist.pending_steps = scored / self.dt, self.dt
        return pay

    def _mix(self, moto: float, env_reward: float, success: bool) -> float:
        return float(self.moto_weight * moto + self.env_weight * env_reward + self.success_bonus * float(success))


def _frame_from(env: gym.Env, obs: Any) -> Any:
    if isinstance(obs, dict) and "pixels" in obs:
        return obs["pixels"]
    if isinstance(obs, np.ndarray) and obs.dtype == np.uint8 and obs.ndim == 3:
        return obs
    return env.render()


class MotoReward(gym.Wrapper, gym.utils.RecordConstructorArgs, _MotoRewardCore):
    """Reward = Moto-GPT's likelihood of the motion just made (see the module docstring).

    Example:
        >>> import moto_rl.envs as E
        >>> env = E.MotoReward(E.make("drawer-open"))            # doctest: +SKIP
        >>> obs, info = env.reset(seed=0)                        # doctest: +SKIP
        >>> obs, r, term, trunc, info = env.step(env.action_space.sample())  # doctest: +SKIP
    """

    def __init__(self, env: gym.Env, model: str | MotoPrior = "moto-metaworld", instruction: str | None = None,
                 task: str | None = None, mode: str = "conditional", score: str | None = None,
                 window: int | None = None, context: str = "chunked", normalize: str = "running",
                 moto_weight: float = 1.0, env_weight: float = 0.0, success_bonus: float = 0.0,
                 spread: str = "last", clip: float = 5.0):
        gym.utils.RecordConstructorArgs.__init__(self, instruction=instruction, task=task, mode=mode,
                                                 score=score, window=window, context=context,
                                                 normalize=normalize,
                                                 moto_weight=moto_weight, env_weight=env_weight,
                                                 success_bonus=success_bonus, spread=spread, clip=clip)
        gym.Wrapper.__init__(self, env)
        task = task or getattr(getattr(env.unwrapped, "task", None), "name", None)
        self._setup(model, instruction, task, mode, score, window, context, normalize, moto_weight,
                    env_weight, success_bonus, spread, clip, n_envs=1)
        self._hist = _History()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._hist.reset()
        self.streams.reset(0, self._check_frame(_frame_from(self.env, obs), "reset()"))
        return obs, info

    def step(self, action):
        if not self.streams.started(0):
            raise RuntimeError("call reset() before step()")
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        h = self._hist
        h.t += 1
        scored = None
        if h.t % self.dt == 0:
            raw = self._score([0], [self._check_frame(_frame_from(self.env, obs), "step()")])
            info = dict(info)
            info["moto_log_prob"] = float(raw[0])
            scored = float(self._terms(raw, [h.t // self.dt])[0])
        reward = self._mix(self._moto_term(h, scored), float(env_reward), bool(info.get("success", False)))
        return obs, reward, terminated, truncated, info


class MotoRewardVector(gym.vector.VectorWrapper, _MotoRewardCore):
    """The vector-env twin of :class:`MotoReward`: all sub-envs scored in one forward pass.

    Handles Gymnasium's autoreset modes ``next_step`` (default) and ``same_step``; gives the same
    rewards as one :class:`MotoReward` per sub-env (tested).
    """

    def __init__(self, env: gym.vector.VectorEnv, model: str | MotoPrior = "moto-metaworld",
                 instruction: str | None = None, task: str | None = None, mode: str = "conditional",
                 score: str | None = None, window: int | None = None, context: str = "chunked",
                 normalize: str = "running",
                 moto_weight: float = 1.0, env_weight: float = 0.0, success_bonus: float = 0.0,
                 spread: str = "last", clip: float = 5.0):
        super().__init__(env)
        if task is None:
            envs = getattr(env, "envs", None)
            task = getattr(getattr(envs[0].unwrapped, "task", None), "name", None) if envs else None
        self._setup(model, instruction, task, mode, score, window, context, normalize, moto_weight,
                    env_weight, success_bonus, spread, clip, n_envs=env.num_envs)
        mode_ = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        self._same_step = str(getattr(mode_, "value", mode_)) == "SameStep" or mode_ == gym.vector.AutoresetMode.SAME_STEP
        self._hists = [_History() for _ in range(self.num_envs)]
        self._needs_reset = np.zeros(self.num_envs, bool)

    def _frames(self, obs: Any) -> list[np.ndarray]:
        if isinstance(obs, dict) and "pixels" in obs:
            batch = obs["pixels"]
        elif isinstance(obs, np.ndarray) and obs.dtype == np.uint8 and obs.ndim == 4:
            batch = obs
        else:
            batch = self.env.render()
            if batch is None:
                raise ValueError("the vector env has neither pixel observations nor render()")
        return [self._check_frame(f, "the vector env") for f in batch]

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        for i, (h, f) in enumerate(zip(self._hists, self._frames(obs))):
            h.reset()
            self.streams.reset(i, f)
        self._needs_reset[:] = False
        return obs, info

    def step(self, actions):
        obs, env_rewards, terms, truncs, infos = self.env.step(actions)
        frames = self._frames(obs)
        n = self.num_envs
        scored: list[float | None] = [None] * n
        due = []
        for i, h in enumerate(self._hists):
            if self._needs_reset[i]:  # next_step autoreset: this obs is the reset obs
                h.reset()
                self.streams.reset(i, frames[i])
                continue
            h.t += 1
            if h.t % self.dt == 0:
                due.append(i)
        raw_all = np.full(n, np.nan)
        if due:
            last_frames = frames
            if self._same_step and "final_obs" in infos:
                last_frames = list(frames)
                for i in due:
                    if (terms[i] or truncs[i]) and infos["_final_obs"][i]:
                        fo = infos["final_obs"][i]
                        last_frames[i] = self._check_frame(fo["pixels"] if isinstance(fo, dict) else fo,
                                                           "final_obs")
            raw = self._score(due, [last_frames[i] for i in due])
            norm = self._terms(raw, [self._hists[i].t // self.dt for i in due])
            for k, i in enumerate(due):
                scored[i] = float(norm[k])
                raw_all[i] = raw[k]
        success = infos.get("success", np.zeros(n, bool))
        rewards = np.zeros(n, dtype=np.float64)
        for i, h in enumerate(self._hists):
            if self._needs_reset[i]:
                rewards[i] = float(env_rewards[i]) * self.env_weight
                continue
            rewards[i] = self._mix(self._moto_term(h, scored[i]), float(env_rewards[i]), bool(success[i]))
        if due:
            infos = dict(infos)
            infos["moto_log_prob"] = raw_all
            infos["_moto_log_prob"] = np.isfinite(raw_all) | np.isin(np.arange(n), due)
        done = np.logical_or(terms, truncs)
        if self._same_step:
            for i in np.flatnonzero(done):
                self._hists[i].reset()
                self.streams.reset(int(i), frames[i])
            self._needs_reset[:] = False
        else:
            self._needs_reset = done.copy()
        return obs, rewards, terms, truncs, infos
