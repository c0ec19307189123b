"""Does MotoReward tell the RL policy's successful episodes from its failed ones?

The ranking benchmark compares the expert with synthetic failures. RL needs something narrower:
among the episodes the policy being fine-tuned actually produces, a higher MotoReward return
should mean more success. This benchmark rolls the start policy out the way RL training does
(Gaussian actions sampled every env step, fixed-length episodes: success does not end them), and
scores every episode with each prior given, on the same episodes. An episode's MotoReward return
with chunked windows is its ranking score times its number of pairs (the ranker's per-pair
curves, combined with the prior's `reward_score`), and all episodes have the same length, so the
return is compared through that score.

Prints, per prior, the AUC of the return for "succeeded" against "failed" (the probability that a
random successful episode out-scores a random failed one; 0.5 = no signal) and the mean return of
each class, for the prior's `reward_score` (the RESULT line) and beside it for the other scores,
and the AUC of each chunked reward window (8 pairs) alone: where in the episode the signal is.

    python benchmarks/reward_alignment.py --policy runs/policy --episodes 30 \
        --models moto-metaworld,/path/to/another/prior [--cache runs/alignment_episodes]

``--cache DIR`` keeps the rollouts (``DIR/<task>_<seed>_<steps>.npz``), so another prior or
score is compared on the very same episodes without the simulator.

``--action-std S`` samples the actions with std ``S`` (RL's ``--action-std``) instead of the std
the policy folder holds, for the start policy and every ``--against`` policy; the cache file names
carry it (``..._std0.1.npz``).

``--context sliding`` scores the episodes the way ``--reward_context sliding`` pays RL (every pair
with the W - 1 pairs before it as context, by MotoReward's own scorer) instead of the default
chunked windows; only the prior's ``reward_score`` is scored, and the RESULT names end in
``_sliding``. The per-window lines then cut the same pair spans as the chunked ones.

``--window W`` scores with MotoReward windows of W pairs instead of the GPT's ``sequence_length``
(``--window 1``: every pair is judged from the key frame just before it, the state it starts
from, with no earlier pairs); the reward score only, RESULT names end in ``_w<W>``.

``--cap-demos DIR --cap-n N`` caps every pair's value at the mean value of the task's first N expert
demos in DIR for that pair position, as ``moto-rl train --reward_cap demos`` does (the reward score
only; RESULT names end in ``_cap``): does the cap keep success apart, and does it take away what a
hacking policy gained?

``--against P1,P2`` rolls other policies (for example RL-fine-tuned ones) out the same way, on the
same seeds, and asks whether the prior prefers their motion to the start policy's: per policy, its
sampled success rate, its mean return, and the AUC of its episodes against the start policy's
successful ones (above 0.5: the prior scores this policy's motion above motion that opens the
drawer; if the policy itself mostly fails, that is reward hacking), overall and per reward window.
Their rollouts are cached too, keyed by the policy folder's path: clear the cache when the weights
in a folder change. RESULT lines name them ``against0``, ``against1``, ... in the order given.
"""
from __future__ import annotations

import argparse
import hashlib
import time
from pathlib import Path

import numpy as np
import torch

import moto_rl.envs as E
from moto_rl.envs.evaluate import policy_instruction
from moto_rl.policy import MotoPolicy
from moto_rl.ranking import auc, chunked_windows, combine_scores, get_prior, score_trajectories
from moto_rl.reward import CONTEXTS, REWARD_SCORES, MotionScorer, cap_scores


def rollouts(policy: MotoPolicy, task: str, episodes: int, seed: int, steps: int):
    spec = E.get_task(task)
    text = policy_instruction(policy, spec.name)
    env = E.make(task, image_size=policy.config.image_size, camera=policy.config.camera, max_episode_steps=steps)
    gen = torch.Generator().manual_seed(seed)
    out = []
    try:
        for e in range(episodes):
            obs, _ = env.reset(seed=seed + e)
            frames, success = [obs["pixels"]], False
            for _ in range(steps):
                with torch.no_grad():
                    dist = policy.distribution(obs["pixels"][None], [text])
                    a = dist.loc + dist.scale * torch.randn(dist.loc.shape, generator=gen)
                obs, _, terminated, truncated, info = env.step(a[0].numpy())
                frames.append(obs["pixels"])
                success = success or bool(info.get("success", False))
                if terminated or truncated:
                    break
            out.append((np.stack(frames), success))
            print(f"  episode {e}: {'success' if success else 'failed'}", flush=True)
    finally:
        env.close()
    return out


def pair_rewards(frames: list[np.ndarray], prior, task: str, context: str,
                 window: int | None = None) -> list[np.ndarray]:
    """Per episode, MotoReward's raw value of every pair (the prior's ``reward_score``), computed by
    the reward's own scorer with the given ``context`` and ``window``: exactly what RL is paid
    before normalising."""
    scorer = MotionScorer(prior, score=prior.info.reward_score, context=context, window=window)
    return [scorer.episode_scores(f[::prior.dt], prior.instruction(task)) for f in frames]


def per_pair(frames: list[np.ndarray], prior, task: str, context: str, window: int | None = None,
             cap: np.ndarray | None = None) -> dict[str, list[np.ndarray]]:
    """Per score, per episode, the per-pair values. ``chunked`` with the GPT's own window: every
    score, from the ranker's conditional and unconditional curves (the same windows); otherwise
    (``sliding``, another ``window``, or a ``cap``): the reward score only, from MotoReward's
    scorer, each pair capped at ``cap`` for its position (as ``MotoReward.set_cap``)."""
    if cap is not None:
        raw = per_pair(frames, prior, task, context, window)[prior.info.reward_score]
        return {prior.info.reward_score: [cap_scores(r, np.arange(1, len(r) + 1), cap) for r in raw]}
    if context == "sliding" or window:
        return {prior.info.reward_score: pair_rewards(frames, prior, task, context, window)}
    res = score_trajectories(frames, task=task, model=prior, score="conditional")
    return {s: [combine_scores(r.conditional, r.unconditional, s, prior.info.contrast_weight) for r in res]
            for s in REWARD_SCORES}


def span_scores(pairs: list[np.ndarray], lo: int = 0, hi: int | None = None) -> np.ndarray:
    """Per episode, the mean per-pair value of its pairs ``lo:hi`` (all of them by default); scores
    are linear in the log-likelihoods, so this is the score of the span."""
    return np.array([float(p[lo:hi].mean()) for p in pairs])


def save_examples(eps, path: Path, every: int = 25) -> None:
    """First successful and first failed episode, one frame every ``every`` steps, one row each."""
    from PIL import Image

    rows = []
    for want in (True, False):
        hit = [f for f, ok in eps if ok == want]
        if hit:
            rows.append(np.concatenate([hit[0][t] for t in range(0, len(hit[0]), every)], axis=1))
    width = min(r.shape[1] for r in rows)
    img = np.concatenate([r[:, :width] for r in rows], axis=0)
    Image.fromarray(img).resize((img.shape[1] * 2, img.shape[0] * 2), Image.NEAREST).save(path)
    print(f"wrote {path} (top: first success, bottom: first failure; a frame every {every} steps)")


def cached_rollouts(args, policy_dir: str, suffix: str) -> list[tuple[np.ndarray, bool]]:
    """``--episodes`` sampled rollouts of ``policy_dir``, from ``--cache`` when it holds them."""
    if args.action_std:
        suffix += f"_std{args.action_std:g}"
    cache = Path(args.cache) / f"{args.task}_{args.seed}_{args.steps}{suffix}.npz" if args.cache else None
    if cache is not None and cache.is_file():
        d = np.load(cache)
        eps = [(d[f"frames_{i}"], bool(d["success"][i])) for i in range(len(d["success"]))][:args.episodes]
    else:
        policy = MotoPolicy.from_pretrained(policy_dir).eval()
        if args.action_std:
            policy.set_std(args.action_std)
        eps = rollouts(policy, args.task, args.episodes, args.seed, args.steps)
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            tmp = cache.with_suffix(".tmp.npz")
            np.savez_compressed(tmp, success=np.array([s for _, s in eps]),
                                **{f"frames_{i}": f for i, (f, _) in enumerate(eps)})
            tmp.replace(cache)
    if len(eps) < args.episodes:
        raise ValueError(f"{cache} holds {len(eps)} episodes, fewer than --episodes {args.episodes}")
    return eps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", required=True, help="the RL start policy (a MotoPolicy folder)")
    ap.add_argument("--task", default="drawer-open")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--steps", type=int, default=200, help="episode length (RL training's --max_steps)")
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--models", default="moto-metaworld", help="comma-separated priors (names or folders)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--action-std", type=float, default=0.0,
                    help="sample actions with this std (RL's --action-std); 0 = the std the policy folder holds")
    ap.add_argument("--cache", default="", help="episode cache folder ('' = no cache)")
    ap.add_argument("--against", default="", help="comma-separated policies rolled out the same way and "
                    "compared with the start policy's successes")
    ap.add_argument("--context", default="chunked", choices=CONTEXTS,
                    help="MotoReward's windows (RL's --reward_context); 'sliding' scores only the reward score")
    ap.add_argument("--window", type=int, default=0,
                    help="pairs per MotoReward window (1 = each pair judged from the frame just before it); "
                         "0 = the GPT's sequence_length")
    ap.add_argument("--cap-demos", default="", help="demo folder: cap every pair at these demos' mean value "
                    "for its position, as `moto-rl train --reward_cap demos` does ('' = no cap)")
    ap.add_argument("--cap-n", type=int, default=10, help="how many demos the cap is computed from (train's --demos)")
    ap.add_argument("--examples", default="", help="write a strip of a successful and a failed episode here "
                    "(and one per --against policy beside it, named <stem>_against<i>)")
    args = ap.parse_args()
    # RESULT names of a non-default context or window
    suffix = (("" if args.context == "chunked" else f"_{args.context}") + (f"_w{args.window}" if args.window else "")
              + ("_cap" if args.cap_demos else ""))
    if args.window < 0:
        ap.error(f"--window must be >= 1 (or 0 = the GPT's sequence_length), got {args.window}")
    if args.action_std < 0:
        ap.error(f"--action-std must be >= 0 (0 = the policy's own std), got {args.action_std}")
    torch.set_num_threads(args.threads)
    t0 = time.time()
    eps = cached_rollouts(args, args.policy, "")
    ok = np.array([s for _, s in eps])
    print(f"{args.task}: {ok.sum()} of {len(ok)} sampled episodes succeed")
    against = {p: cached_rollouts(args, p, "_" + hashlib.sha1(str(Path(p).resolve()).encode()).hexdigest()[:8])
               for p in filter(None, args.against.split(","))}
    for i, (p, other) in enumerate(against.items()):
        print(f"{p}: {sum(s for _, s in other)} of {len(other)} sampled episodes succeed")
        if args.examples:
            ex = Path(args.examples)
            save_examples(other, ex.with_name(f"{ex.stem}_against{i}{ex.suffix}"))
    if args.examples:
        save_examples(eps, Path(args.examples))
    for m in args.models.split(","):
        prior = get_prior(m)
        cap = None
        if args.cap_demos:  # the levels `moto-rl train --reward_cap demos` computes from its demos
            from moto_rl.training.policy_train import select_demos

            scorer = MotionScorer(prior, score=prior.info.reward_score, context=args.context,
                                  window=args.window or None)
            cap = scorer.reference_scores(select_demos(args.cap_demos, args.task, "expert", args.cap_n),
                                          prior.instruction(args.task))
            print(f"{m}: cap per pair position from {args.cap_n} demos: {np.round(cap, 3).tolist()}")
        scored = per_pair([f for f, _ in eps], prior, args.task, args.context, args.window, cap)
        pairs = args.steps // prior.dt
        rs = prior.info.reward_score
        window, n = prior.gpt.config.sequence_length, len(scored[rs][0])
        ends = dict(chunked_windows(n, window))  # first pair of each reward window -> its end
        windows = list(ends)
        s_windows = [span_scores(scored[rs], lo, ends[lo]) for lo in windows]  # the start's, scored once

        def window_label(lo: int) -> str:
            return f"steps {lo * prior.dt}-{ends[lo] * prior.dt}"

        def window_return(v: np.ndarray, lo: int) -> float:
            """Mean return of the window starting at pair ``lo`` from its per-episode mean pair values."""
            return float(v.mean()) * (ends[lo] - lo) if len(v) else float("nan")

        for score in scored:
            s = span_scores(scored[score])
            a = auc(s[ok], s[~ok])
            means = {name: float(s[mask].mean() * pairs) if mask.any() else float("nan")
                     for name, mask in (("succeeded", ok), ("failed", ~ok))}
            mark = " (its reward_score)" if score == prior.info.reward_score else ""
            print(f"{m} {score}{mark}: AUC {a:.3f}; mean return succeeded {means['succeeded']:.3f}, "
                  f"failed {means['failed']:.3f}")
            if score == prior.info.reward_score:
                print(f"  per reward window ({window} pairs = {window * prior.dt} env steps): "
                      + "  ".join(f"{window_label(lo)}: AUC {auc(v[ok], v[~ok]):.2f}"
                                  for lo, v in zip(windows, s_windows)))
                print(f"RESULT reward_auc_{Path(m).name.replace('-', '_')}{suffix} {a:.3f}")
        s_ok = span_scores(scored[rs])[ok]  # the start policy's successes, overall and per window, scored once
        s_ok_windows = [v[ok] for v in s_windows]
        if against:  # what each window paid the start policy, to read the against policies' returns by
            print("  start policy's mean return per reward window (all / succeeded / failed): " + "  ".join(
                f"{window_label(lo)}: {window_return(v, lo):.3f} / "
                f"{window_return(v[ok], lo):.3f} / {window_return(v[~ok], lo):.3f}" for lo, v in zip(windows, s_windows)))
        for i, (p, other) in enumerate(against.items()):
            o_res = per_pair([f for f, _ in other], prior, args.task, args.context, args.window, cap)[rs]
            o, o_ok = span_scores(o_res), np.array([s for _, s in other])
            print(f"{m} against {p}: sampled success {o_ok.mean():.3f}, mean return {o.mean() * pairs:.3f}; "
                  f"AUC of its episodes over the start policy's successes {auc(o, s_ok):.3f} "
                  f"(its failed episodes only: {auc(o[~o_ok], s_ok):.3f})")
            per_window = [f"{window_label(lo)}: AUC {auc(o_win, s_win):.2f}, mean return {window_return(o_win, lo):.3f}"
                          for lo, s_win, o_win in zip(windows, s_ok_windows,
                                                      (span_scores(o_res, lo, ends[lo]) for lo in windows))]
            print("  per reward window, its episodes over the start policy's successes: " + "  ".join(per_window))
            print(f"RESULT against{i}_over_start_success_auc{suffix} {auc(o, s_ok):.3f}")
            print(f"RESULT against{i}_sampled_success_rate {o_ok.mean():.3f}")
    print(f"RESULT sampled_success_rate {ok.mean():.3f}")
    print(f"minutes {(time.time() - t0) / 60:.1f}")


if __name__ == "__main__":
    main()
