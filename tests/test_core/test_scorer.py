"""MotionScorer: the contrast score equals its definition computed term by term."""
import numpy as np
import pytest
import torch

from moto_rl.reward import MotionScorer
from tests.tiny_prior import SIZE, tiny_prior


def test_contrast_score_matches_separate_passes():
    prior = tiny_prior(dt=2, steps=3)
    prior.info.contrast_weight = 0.7
    rng = np.random.default_rng(0)
    ctx = rng.integers(0, 255, (2, SIZE, SIZE, 3), dtype=np.uint8)
    ids = [torch.randint(0, 128, (2, 8)), torch.randint(0, 128, (3, 8))]
    got = MotionScorer(prior, mode="conditional", score="contrast").score(ctx, ids, ["open the drawer"] * 2)
    want = []
    for b, x in enumerate(ids):
        lp_c = prior.gpt.log_prob(ctx[b:b + 1], ["open the drawer"], x[None])[0, -1].mean().item()
        lp_u = prior.gpt.log_prob(ctx[b:b + 1], [""], x[None])[0, -1].mean().item()
        want.append(lp_c + 0.7 * (lp_c - lp_u))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)


@pytest.mark.parametrize("mode", ["conditional", "joint"])
@pytest.mark.parametrize("score", ["conditional", "contrast"])
def test_streamed_windows_match_full_recompute(mode, score):
    """EpisodeStreams scores each new pair with a KV cache; the numbers are those of a full pass
    over its window: consecutive windows of W pairs ("chunked") or the last W pairs ("sliding")."""
    prior = tiny_prior(dt=2, steps=3)
    rng = np.random.default_rng(1)
    keys = rng.integers(0, 255, (2, 9, SIZE, SIZE, 3), dtype=np.uint8)  # 2 envs, 9 key frames
    instr = "open the drawer"
    ids = [prior.tokenizer.tokenize(k[:-1], k[1:]) for k in keys]  # (8, 8) each
    for context in ("chunked", "sliding"):
        scorer = MotionScorer(prior, mode=mode, score=score, context=context)
        streams = scorer.streams(2, instr)
        for e in range(2):
            streams.reset(e, keys[e, 0])
        got = np.stack([streams.step([0, 1], [keys[0, n], keys[1, n]]) for n in range(1, 9)], 1)
        for e in range(2):
            for n in range(1, 9):  # pair n = (K_{n-1}, K_n)
                start = 3 * ((n - 1) // 3) if context == "chunked" else max(0, n - 3)
                want = scorer.score(keys[e, start:start + 1], [ids[e][start:n]], [instr])[0]
                np.testing.assert_allclose(got[e, n - 1], want, atol=1e-5, err_msg=f"{context} env {e} pair {n}")


def test_streams_score_envs_at_different_phases_in_one_pass():
    prior = tiny_prior(dt=2, steps=3)
    rng = np.random.default_rng(2)
    keys = rng.integers(0, 255, (6, SIZE, SIZE, 3), dtype=np.uint8)
    scorer = MotionScorer(prior, score="contrast")
    both, alone = scorer.streams(2, "go"), scorer.streams(1, "go")
    both.reset(0, keys[0])
    alone.reset(0, keys[0])
    both.step([0], [keys[1]])  # env 0 one pair ahead of env 1
    alone.step([0], [keys[1]])
    both.reset(1, keys[0])
    got = both.step([0, 1], [keys[2], keys[1]])
    np.testing.assert_allclose(got[0], alone.step([0], [keys[2]])[0], atol=1e-5)
    alone.reset(0, keys[0])
    np.testing.assert_allclose(got[1], alone.step([0], [keys[1]])[0], atol=1e-5)
    with pytest.raises(ValueError, match="unknown context"):
        MotionScorer(prior, context="tumbling")


def test_reference_scores_are_the_per_position_mean_of_the_episodes_curves():
    """Arrays are every env step (key frames every dt); Episodes pick their key frames by
    frame_index; a shorter episode keeps its last pair's value after its end."""
    from moto_rl.data import Episode

    prior = tiny_prior(dt=2, steps=3)
    scorer = MotionScorer(prior, score="conditional")
    rng = np.random.default_rng(3)
    long = rng.integers(0, 255, (11, SIZE, SIZE, 3), dtype=np.uint8)  # 11 steps: 6 key frames, 5 pairs
    short = rng.integers(0, 255, (7, SIZE, SIZE, 3), dtype=np.uint8)  # 4 key frames, 3 pairs
    instr = "open the drawer"
    c_long, c_short = scorer.episode_scores(long[::2], instr), scorer.episode_scores(short[::2], instr)
    assert c_long.shape == (5,) and c_short.shape == (3,)
    want = (c_long + np.concatenate([c_short, [c_short[-1]] * 2])) / 2
    np.testing.assert_allclose(scorer.reference_scores([long, short], instr), want)
    # the same long episode stored every step, as the data format keeps it: frame_index picks K_n
    ep = Episode(frames=long, frame_index=np.arange(11, dtype=np.int32), actions=np.zeros((10, 4), np.float32),
                 rewards=np.zeros(10, np.float32), successes=np.zeros(10, bool), states=np.zeros((11, 3), np.float32),
                 meta={"task": "reach"})
    np.testing.assert_allclose(scorer.reference_scores([ep], instr), c_long)
    with pytest.raises(ValueError, match="at least 2"):
        scorer.reference_scores([long[:2]], instr)
    gappy = Episode(frames=long[::3], frame_index=np.arange(0, 11, 3, dtype=np.int32),  # steps 0, 3, 6, 9
                    actions=np.zeros((10, 4), np.float32), rewards=np.zeros(10, np.float32),
                    successes=np.zeros(10, bool), states=np.zeros((11, 3), np.float32), meta={"task": "reach"})
    with pytest.raises(ValueError, match="a frame every 2 env steps"):
        scorer.reference_scores([gappy], instr)
    with pytest.raises(ValueError, match="at least one episode"):
        scorer.reference_scores([], instr)


def test_window_ranges_and_last_window_start_follow_the_chunked_windows():
    scorer = MotionScorer(tiny_prior(dt=2, steps=3))  # windows of 3 pairs: 1-3 | 4-6 | 7-...
    assert [scorer.last_window_start(n) for n in (0, 1, 3, 4, 6, 7, 15)] == [1, 1, 1, 4, 4, 7, 13]
    assert scorer.window_ranges(7) == [(0, 3), (3, 6), (6, 7)]  # 0-based pair ranges, the last one cut
    assert scorer.window_ranges(6) == [(0, 3), (3, 6)] and scorer.window_ranges(0) == []


def test_ranking_benchmark_variants_read_the_chunked_windows(monkeypatch):
    """benchmarks/ranking.py --variants: pmi over the first / last / best window of the GPT's chunked
    windows, the median pair and the clipped mean, from per-pair curves; an unknown --score is
    refused by name before any prior is loaded."""
    import runpy
    import sys
    from pathlib import Path

    script = str(Path(__file__).parents[2] / "benchmarks" / "ranking.py")
    v = runpy.run_path(script)["VARIANTS"]
    c, u = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), np.zeros(7)  # windows of 3: 0-2 | 3-5 | 6
    assert v["pmi/first-window"](c, u, 3) == 1.0 and v["pmi/last-window"](c, u, 3) == 6.0
    assert v["pmi/max-window"](c, u, 3) == 6.0 and v["pmi/window-mean"](c, u, 3) == (1.0 + 4.0 + 6.0) / 3
    assert v["pmi/median-pair"](c, u, 3) == 3.0 and v["pmi/clipped-0.5"](c - 3.0, u, 3) == 0.0
    assert v["pmi/last-window"](c, c, 3) == 0.0  # the instruction explains nothing
    monkeypatch.setattr(sys, "argv", ["ranking.py", "--score", "pmi/everything"])
    with pytest.raises(SystemExit, match="unknown --score 'pmi/everything'"):
        runpy.run_path(script, run_name="__main__")


def test_instruction_swap_benchmark_rescores_cached_groups(tmp_path, monkeypatch, capsys):
    """benchmarks/instruction_swap.py rescores ranking.py's cached groups under another task's
    instruction: one RESULT per pair and their mean, equal to what the ranker's curves give; a
    task without cached groups, or without an instruction in the prior, is refused by name."""
    import runpy
    import sys
    from pathlib import Path

    from moto_rl.ranking import pair_log_likelihoods
    from tests.tiny_prior import save_tiny_prior

    prior_dir = save_tiny_prior(tmp_path / "prior")
    cache = tmp_path / "groups"
    cache.mkdir()
    rng = np.random.default_rng(0)
    groups = [{c: rng.integers(0, 255, (9, SIZE, SIZE, 3), dtype=np.uint8) for c in ("expert", "failed", "noisy", "random")}
              for _ in range(2)]
    for seed, g in zip((10, 9), groups):  # sorted by seed (9 first), not by name ("10" first)
        np.savez(cache / f"drawer-open_{seed}.npz", **g)
    script = str(Path(__file__).parents[2] / "benchmarks" / "instruction_swap.py")
    first = runpy.run_path(script)["cached_groups"](cache, "drawer-open", 1)
    assert len(first) == 1 and np.array_equal(first[0]["expert"], groups[1]["expert"])
    monkeypatch.setattr(sys, "argv", ["instruction_swap.py", "--model", str(prior_dir), "--cache", str(cache),
                                      "--pairs", "drawer-open:reach", "--groups", "1"])
    runpy.run_path(script, run_name="__main__")
    results = {l.split()[1]: float(l.split()[2]) for l in capsys.readouterr().out.splitlines() if l.startswith("RESULT")}
    assert set(results) == {"instruction_gap_drawer_open_vs_reach", "instruction_gap_mean"}
    ll, _ = pair_log_likelihoods([groups[1]["expert"]], ["open the drawer", "", "reach the goal position"],
                                 str(prior_dir))[0]  # --groups 1: the lowest seed's group only
    assert results["instruction_gap_drawer_open_vs_reach"] == pytest.approx(float((ll[0] - ll[2]).mean()), abs=1e-3)
    assert results["instruction_gap_mean"] == results["instruction_gap_drawer_open_vs_reach"]
    for pairs, message in (("reach:drawer-open", "no cached groups for 'reach'"),
                           ("drawer-open:door-close", r"no instruction for \['door-close'\]")):
        monkeypatch.setattr(sys, "argv", ["instruction_swap.py", "--model", str(prior_dir), "--cache", str(cache),
                                          "--pairs", pairs])
        with pytest.raises(SystemExit, match=message):
            runpy.run_path(script, run_name="__main__")
