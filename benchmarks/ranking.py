"""Does Moto's likelihood judge motion? Expert vs purposeful failure vs noisy failure vs random.

Each group starts four policies from one initial state (a fresh seed, never used in training):

* ``expert``    Meta-World's scripted policy (kept only if it succeeds);
* ``failed``    the *purposeful failure*, in one of two forms (``--failure``):
                ``perturbed`` (default): the expert aimed at a perturbed target (object and goal
                shifted 12 cm in a random x-y direction; kept only if it fails);
                ``stopped``: the expert stopping half way (at half its steps to success, else a
                third or a quarter), then holding still to the end (kept only if it fails);
* ``noisy``     the expert with Gaussian action noise sigma=1.0 and 30% repeats (kept if it fails);
* ``random``    uniform random actions.

All four run for the expert's episode length, recorded at the env's step rate with the pixel env's
default settings, and are scored with ``moto_rl.ranking``. Prints pairwise accuracies and the
triplet accuracy (expert > failed > random) for training and held-out tasks; per task, the
headline score's accuracies; per split, each class's mean per-token log-likelihood with and
without the instruction.

    python benchmarks/ranking.py [--model moto-metaworld] [--groups 50] [--score contrast]
        [--cache runs/ranking_groups] [--posterior] [--variants] [--seed 100000]
        [--tokenizer DIR] [--gpt DIR] [--failure perturbed|stopped]

Groups are cached as ``CACHE/<task>_<seed>.npz`` (a seed that gave no group leaves a ``.none``
file), so a rerun (another model, another score) skips the simulator. Every group is scored
once: all scores come from its per-pair conditional and unconditional curves. ``--posterior``
adds the ``posterior`` score (``moto_rl.ranking``): log p(instruction | motion) among all the
prior's task instructions (50 Moto-GPT passes per window instead of 2). ``--variants`` adds
``pmi`` taken over part of the trajectory or made robust to single pairs (``VARIANTS``), from the
same curves: is the whole-trajectory mean the right way to read them? ``--seed`` moves the groups
to other start states (another 50 groups per split), to see how much the figures owe to the seeds.
``--tokenizer`` / ``--gpt`` score with other models under ``--model``'s prior settings (dt, camera,
instructions, held-out tasks, score): a pipeline's ``tokenizer/final`` and a Moto-GPT trainer
checkpoint's ``model`` folder, to measure a checkpoint without packaging it. ``--failure stopped``
swaps each group's purposeful failure for the stopped expert (cached as
``CACHE/stopped/<task>_<seed>.npz``); the other three classes are the cached groups' own.
"""
from __future__ import annotations

import argparse
import time
from functools import partial
from pathlib import Path

import numpy as np

import moto_rl.envs as E
from moto_rl.envs.policies import make_policy
from moto_rl.models.gpt import MotoGPT
from moto_rl.models.tokenizer import LatentMotionTokenizer
from moto_rl.prior import MotoPrior
from moto_rl.ranking import (SCORES, chunked_windows, combine_scores, get_prior, instruction_posterior,
                             pair_log_likelihoods, scoring_texts)

CLASSES = ("expert", "failed", "noisy", "random")
FAILURES = ("perturbed", "stopped")
STOP_FRACTIONS = (1 / 2, 1 / 3, 1 / 4)  # ``stopped``: where it stops, as a share of the expert's steps to success
CHEAP = [s for s in SCORES if s != "posterior"]  # from the conditional and unconditional curves alone


def _window_means(v: np.ndarray, window: int) -> list[float]:
    return [float(v[lo:hi].mean()) for lo, hi in chunked_windows(len(v), window)]


# ``--variants``: (per-pair conditional curve, unconditional curve, the GPT's window) -> a value
VARIANTS = {
    "pmi/first-window": lambda c, u, w: _window_means(c - u, w)[0],
    "pmi/last-window": lambda c, u, w: _window_means(c - u, w)[-1],
    "pmi/max-window": lambda c, u, w: max(_window_means(c - u, w)),
    "pmi/window-mean": lambda c, u, w: float(np.mean(_window_means(c - u, w))),
    "pmi/median-pair": lambda c, u, w: float(np.median(c - u)),
    "pmi/clipped-0.5": lambda c, u, w: float(np.clip(c - u, -0.5, 0.5).mean()),
    "c-1.1u": lambda c, u, w: float((c - 1.1 * u).mean()),
}


def rollout(env, policy, env_seed: int, policy_seed: int, steps: int | None, max_steps: int = 200,
            stop_after: int = 16):
    """(frames at the env step rate from ``reset(seed=env_seed)``, success, the first success's step
    or None); ``steps=None`` runs the expert's way (until ``stop_after`` steps after success, at most
    ``max_steps``)."""
    policy.reset(policy_seed)
    obs, _ = env.reset(seed=env_seed)
    frames, success, first = [obs["pixels"]], False, None
    for t in range(steps or max_steps):
        obs, _, term, trunc, info = env.step(policy(obs["state"]))
        frames.append(obs["pixels"])
        success |= bool(info["success"])
        if success and first is None:
            first = t
        if steps is None and first is not None and t - first >= stop_after:
            break
        if term or trunc:
            break
    return np.stack(frames), success, first


def make_group(env, spec, seed: int):
    """The four classes from one start state, or None when the expert fails or no failure is found."""
    lo, hi = env.action_space.low, env.action_space.high
    expert, ok, _ = rollout(env, make_policy("expert", spec, lo, hi), seed, seed, None)
    if not ok:
        return None
    n = len(expert) - 1
    group = {"expert": expert}
    others = (("failed", make_policy("perturbed", spec, lo, hi), True),
              ("noisy", make_policy("noisy", spec, lo, hi, noise=1.0), True),
              ("random", make_policy("random", spec, lo, hi), False))
    for name, policy, must_fail in others:
        for attempt in range(4):  # a new perturbation / noise draw, same start state
            frames, success, _ = rollout(env, policy, seed, seed + 7919 * (attempt + 1), n)
            if not (must_fail and success):
                group[name] = frames
                break
        else:
            return None
    return group


def stopped_failure(env, spec, seed: int, steps: int):
    """The expert stopping short of success from the group's start state, run for ``steps`` steps
    (the group's length): {"failed": frames}, or None when it succeeds at every stop."""
    lo, hi = env.action_space.low, env.action_space.high
    _, ok, first = rollout(env, make_policy("expert", spec, lo, hi), seed, seed, None)
    if not ok:
        return None
    for share in STOP_FRACTIONS:
        frames, success, _ = rollout(env, make_policy("stopped", spec, lo, hi, stop_at=int((first + 1) * share)),
                                     seed, seed, steps)
        if not success:
            return {"failed": frames}
    return None


def _cached(path: Path, make, keys) -> dict | None:
    """``make()`` read from / written (atomically) to ``path``; a None result leaves a ``.none`` file."""
    none = path.with_suffix(".none")
    if path.is_file():
        with np.load(path) as z:
            return {c: z[c] for c in keys}
    if none.is_file():
        return None
    g = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    if g is None:
        none.touch()
    else:
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, **g)
        tmp.replace(path)
    return g


def cached_group(env, spec, seed: int, cache: Path | None, failure: str = "perturbed"):
    """make_group (with ``failure``'s purposeful failure), read from / written to ``cache`` when given."""
    if failure not in FAILURES:
        raise ValueError(f"unknown failure {failure!r}; allowed: {list(FAILURES)}")
    base = partial(make_group, env, spec, seed)
    g = base() if cache is None else _cached(cache / f"{spec.name}_{seed}.npz", base, CLASSES)
    if g is None or failure == "perturbed":
        return g
    steps = len(g["expert"]) - 1
    make = partial(stopped_failure, env, spec, seed, steps)
    f = make() if cache is None else _cached(cache / "stopped" / f"{spec.name}_{seed}.npz", make, ("failed",))
    return None if f is None else {**g, **f}


def group_scores(prior, task: str, group: dict, posterior: bool, variants: bool = False
                 ) -> dict[str, dict[str, float]]:
    """score name -> class -> value, from one scoring pass over the group's four trajectories."""
    texts = scoring_texts(prior, prior.instruction(task), posterior)
    lls = pair_log_likelihoods([group[c] for c in CLASSES], texts, prior)
    names = CHEAP + (["posterior"] if posterior else []) + (list(VARIANTS) if variants else [])
    out: dict[str, dict[str, float]] = {s: {} for s in names}
    for c, (ll, _) in zip(CLASSES, lls):
        cond, uncond = ll[0].mean(), ll[1].mean()
        for s in CHEAP:
            out[s][c] = float(combine_scores(cond, uncond, s, prior.info.contrast_weight))
        if posterior:
            out["posterior"][c] = instruction_posterior(ll, prior.gpt.config.per_latent_motion_len)
        if variants:
            for s, f in VARIANTS.items():
                out[s][c] = f(ll[0], ll[1], prior.steps)
    return out


def pairwise(v: dict[str, float]) -> dict[str, bool]:
    """One group's orderings from its class -> score values."""
    return {"expert_over_random": v["expert"] > v["random"], "expert_over_failed": v["expert"] > v["failed"],
            "expert_over_noisy": v["expert"] > v["noisy"], "failed_over_random": v["failed"] > v["random"],
            "triplet": v["expert"] > v["failed"] > v["random"]}


def evaluate(prior, tasks, groups_per_task: int, seed0: int, scores_to_report, cache: Path | None = None,
             headline: str | None = None, failure: str = "perturbed"):
    """Accuracies per score over the tasks' groups. With ``headline``, also prints that score's
    accuracies per task and each class's mean per-token log-likelihood with and without the
    instruction (where a split's ordering goes wrong: the instruction, or motion the GPT finds
    unfamiliar whatever it is told)."""
    acc = {s: {k: [] for k in pairwise(dict.fromkeys(CLASSES, 0.0))} for s in scores_to_report}
    lik = {c: [] for c in CLASSES}
    made = 0
    for task in tasks:
        spec = E.get_task(task)
        env = E.make(task, image_size=prior.info.image_size, camera=prior.info.camera)
        seed, got, task_orders = seed0, 0, []
        while got < groups_per_task and seed < seed0 + groups_per_task * 4:
            g = cached_group(env, spec, seed, cache, failure)
            seed += 1
            if g is None:
                continue
            got += 1
            scores = group_scores(prior, task, g, "posterior" in scores_to_report,
                                  any(s in VARIANTS for s in scores_to_report))
            for s in scores_to_report:
                for k, ok in pairwise(scores[s]).items():
                    acc[s][k].append(ok)
            if headline:
                task_orders.append(pairwise(scores[headline]))
            for c in CLASSES:
                lik[c].append((scores["conditional"][c], scores["unconditional"][c]))
        env.close()
        made += got
        line = f"  {task}: {got} groups"
        if headline and task_orders:
            line += f"; {headline}: " + "  ".join(f"{k}={np.mean([m[k] for m in task_orders]):.2f}" for k in
                                                   ("expert_over_random", "expert_over_failed", "triplet"))
        print(line, flush=True)
    if headline and made:
        print("  mean per-token log-likelihood (with instruction / without): " + "  ".join(
            f"{c} {np.mean([x[0] for x in lik[c]]):.3f} / {np.mean([x[1] for x in lik[c]]):.3f}" for c in CLASSES))
    return {s: {k: float(np.mean(v)) for k, v in a.items()} for s, a in acc.items()}, made


def swap_models(prior: MotoPrior, tokenizer: str, gpt: str) -> MotoPrior:
    """``prior`` with its tokenizer and/or Moto-GPT loaded from other folders; its settings kept."""
    if not tokenizer and not gpt:
        return prior
    tok = LatentMotionTokenizer.from_pretrained(tokenizer) if tokenizer else prior.tokenizer
    model = MotoGPT.from_pretrained(gpt) if gpt else prior.gpt
    return MotoPrior(tok, model, prior.info).eval()  # checks that the two share one codebook


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="moto-metaworld")
    ap.add_argument("--train-tasks", default="drawer-open,reach,button-press,door-open,window-open,"
                                             "push,faucet-open,handle-pull,lever-pull,plate-slide")
    ap.add_argument("--groups", type=int, default=50, help="groups per split (spread over its tasks)")
    ap.add_argument("--score", default="", help="score to report in RESULT lines (default: the prior's)")
    ap.add_argument("--seed", type=int, default=100_000)
    ap.add_argument("--cache", default="runs/ranking_groups", help="group cache folder ('' = no cache)")
    ap.add_argument("--posterior", action="store_true", help="also report the experimental posterior score")
    ap.add_argument("--variants", action="store_true", help="also report pmi over parts of the trajectory "
                                                            "and robust to single pairs (VARIANTS)")
    ap.add_argument("--tokenizer", default="", help="score with this tokenizer folder instead of the prior's")
    ap.add_argument("--gpt", default="", help="score with this Moto-GPT folder instead of the prior's (it must "
                                              "have been trained on the ids of the tokenizer in use)")
    ap.add_argument("--failure", default="perturbed", choices=FAILURES,
                    help="the purposeful failure: the expert aimed at a perturbed target, or stopping half way")
    args = ap.parse_args()
    cache = Path(args.cache) if args.cache else None
    headline_arg = args.score
    scores = CHEAP + (["posterior"] if args.posterior or headline_arg == "posterior" else [])
    if headline_arg and headline_arg not in SCORES and headline_arg not in VARIANTS:
        raise SystemExit(f"unknown --score {headline_arg!r}; allowed: {list(SCORES) + list(VARIANTS)}")
    scores += list(VARIANTS) if args.variants or headline_arg in VARIANTS else []
    prior = swap_models(get_prior(args.model), args.tokenizer, args.gpt)
    headline = args.score or prior.info.score
    train_tasks = [t for t in args.train_tasks.split(",") if t not in prior.info.heldout_tasks]
    held = prior.info.heldout_tasks
    t0 = time.time()
    res = {}
    for split, tasks in (("train", train_tasks), ("heldout", held)):
        per_task = -(-args.groups // len(tasks))
        print(f"{split}: {tasks}")
        res[split], n = evaluate(prior, tasks, per_task, args.seed, scores, cache, headline, args.failure)
        print(f"{split}: {n} groups")
        for s in scores:
            print(f"  score={s:16s} " + "  ".join(f"{k}={v:.2f}" for k, v in res[split][s].items()))
    print(f"minutes {(time.time() - t0) / 60:.1f}; headline score: {headline}; failure: {args.failure}")
    r, h = res["train"][headline], res["heldout"][headline]
    print(f"RESULT expert_over_random_train {r['expert_over_random']:.3f}")
    print(f"RESULT expert_over_failed_train {r['expert_over_failed']:.3f}")
    print(f"RESULT expert_over_noisy_train {r['expert_over_noisy']:.3f}")
    print(f"RESULT failed_over_random_train {r['failed_over_random']:.3f}")
    print(f"RESULT triplet_acc_train {r['triplet']:.3f}")
    print(f"RESULT expert_over_random_heldout {h['expert_over_random']:.3f}")
    print(f"RESULT expert_over_failed_heldout {h['expert_over_failed']:.3f}")
    print(f"RESULT triplet_acc_heldout {h['triplet']:.3f}")


if __name__ == "__main__":
    main()
