"""The shared training loop: the tokenizer and Moto-GPT commands, exact resume, bad inputs."""
import json

import numpy as np
import pytest
import torch

from moto_rl.data import episode_path, write_episode
from moto_rl.models.tokenizer import LatentMotionTokenizer, TokenizerConfig
from moto_rl.training import gpt_train, tokenizer_train
from moto_rl.training.trainer import OptimConfig, TrainerConfig, lr_factor
from tests.test_data.test_format import fake_episode

TINY_TOK = dict(image_size=32, vision={"image_size": 32, "patch_size": 8, "hidden_size": 32, "num_layers": 1},
                mformer_hidden_size=32, mformer_num_layers=1, mformer_intermediate_size=64,
                decoder_hidden_size=32, decoder_num_layers=1, decoder_intermediate_size=64)


def moving_episode(seed: int, n_frames: int = 9, size: int = 32) -> "object":
    """A bright square moving right over a noisy background: motion the tokens can learn."""
    ep = fake_episode(length=(n_frames - 1) * 2, frame_step=2, size=size, seed=seed)
    rng = np.random.default_rng(seed)
    bg = rng.integers(0, 60, (size, size, 3), dtype=np.uint8)
    y, dx = rng.integers(2, size - 10), rng.integers(1, 4)
    for i in range(n_frames):
        f = bg.copy()
        x = (2 + i * dx) % (size - 8)
        f[y:y + 8, x:x + 8] = 250
        ep.frames[i] = f
    return ep


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("episodes")
    for s in range(12):
        write_episode(episode_path(root, "reach", "expert", s), moving_episode(s))
    return root


def tok_cfg(dataset, out, steps=8, **train):
    return tokenizer_train.TokenizerTrainConfig(
        data=str(dataset), dt=2, heldout_fraction=0.2, eval_pairs=16,
        model=TokenizerConfig.cpu(**{k: (dict(v) if isinstance(v, dict) else v) for k, v in TINY_TOK.items()}),
        train=TrainerConfig(out=str(out), steps=steps, batch_size=8, eval_every=4, ckpt_every=2,
                            progress=False, **train),
        optim=OptimConfig(lr=3e-3, warmup_steps=2))


def test_lr_schedule_warmup_then_cosine():
    f = [lr_factor(s, 100, 10, 0.1) for s in range(100)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert f[10] > f[50] > f[99] >= 0.1


def test_tokenizer_training_lowers_loss_and_reports(dataset, tmp_path):
    report = tokenizer_train.run(tok_cfg(dataset, tmp_path / "run", steps=30))
    first, last = report["history"][0], report["history"][-1]
    assert last["recon_mse"] < first["recon_mse"]
    for key in ("copy_mse", "shuffled_mse", "recon_over_copy", "active_codes", "perplexity", "psnr"):
        assert key in last
    model = LatentMotionTokenizer.from_pretrained(tmp_path / "run" / "final")
    assert model.tokenize(np.zeros((2, 32, 32, 3), np.uint8), np.zeros((2, 32, 32, 3), np.uint8)).shape == (2, 8)
    assert json.loads((tmp_path / "run" / "report.json").read_text())["finished"]


def test_kill_and_resume_equals_unbroken_run(dataset, tmp_path, monkeypatch):
    tokenizer_train.run(tok_cfg(dataset, tmp_path / "a", steps=6))
    ref = LatentMotionTokenizer.from_pretrained(tmp_path / "a" / "final").state_dict()

    real_batch = tokenizer_train.TokenizerTask.batch

    def crash_at_5(self, step, gen):
        if step == 5:
            raise KeyboardInterrupt("killed")
        return real_batch(self, step, gen)

    monkeypatch.setattr(tokenizer_train.TokenizerTask, "batch", crash_at_5)
    with pytest.raises(KeyboardInterrupt):
        tokenizer_train.run(tok_cfg(dataset, tmp_path / "b", steps=6))
    monkeypatch.setattr(tokenizer_train.TokenizerTask, "batch", real_batch)
    with pytest.raises(ValueError, match="already holds checkpoints"):
        tokenizer_train.run(tok_cfg(dataset, tmp_path / "b", steps=6))
    tokenizer_train.run(tok_cfg(dataset, tmp_path / "b", steps=6, resume=True))
    got = LatentMotionTokenizer.from_pretrained(tmp_path / "b" / "final").state_dict()
    for k in ref:
        torch.testing.assert_close(got[k], ref[k], rtol=0, atol=0, msg=k)


def test_frame_size_mismatch_is_clear(dataset, tmp_path):
    cfg = tok_cfg(dataset, tmp_path / "c")
    cfg.model = TokenizerConfig.cpu()  # 64 px model, 32 px data
    with pytest.raises(ValueError, match="32 px frames but the tokenizer expects 64 px"):
        tokenizer_train.run(cfg)


def test_gpt_training_reports_topk(dataset, tmp_path, monkeypatch):
    tokenizer_train.run(tok_cfg(dataset, tmp_path / "tok", steps=2))
    from moto_rl.models.gpt import MotoGPTConfig
    from moto_rl.models.vision import VisionEncoderConfig

    model = MotoGPTConfig(n_layer=1, n_head=2, n_embd=32, sequence_length=3, act_pred=False,
                          img_feat_dim=32, patch_feat_dim=32,
                          vision=VisionEncoderConfig(image_size=32, patch_size=8, hidden_size=32, num_layers=1))
    cfg = gpt_train.GPTTrainConfig(
        data=str(dataset), tokenizer=str(tmp_path / "tok" / "final"), dt=2, heldout_fraction=0.2,
        eval_clips=16, model=model, paraphrases="paraphrases/metaworld",
        train=TrainerConfig(out=str(tmp_path / "gpt"), steps=20, batch_size=8, eval_every=10, ckpt_every=10,
                            progress=False),
        optim=OptimConfig(lr=3e-3, warmup_steps=2))
    report = gpt_train.run(cfg)
    h = report["history"]
    assert h[-1]["motion_ce"] < h[0]["motion_ce"]
    assert 0 <= h[-1]["top1"] <= h[-1]["top5"] <= h[-1]["top10"] <= 1
    assert json.loads((tmp_path / "gpt" / "final" / "training.json").read_text())["dt"] == 2
    # the token ids were cached: the same tokenizer and episodes are not tokenised again
    from moto_rl.data.dataset import load_episodes

    eps = load_episodes(dataset, "train", 0.2)
    tok = LatentMotionTokenizer.from_pretrained(tmp_path / "tok" / "final")
    cache = tmp_path / "gpt" / "tokens_train.npz"
    assert cache.is_file()
    fresh = gpt_train.tokenize_episodes(tok, eps, 2)
    monkeypatch.setattr(gpt_train, "tokenize_episodes", lambda *a: pytest.fail("tokenised again"))
    cached = gpt_train.cached_tokenize(tok, tmp_path / "tok" / "final", eps, 2, cache)
    assert all(np.array_equal(a, b) for a, b in zip(fresh, cached)) and len(cached) == len(fresh)
    monkeypatch.setattr(gpt_train, "tokenize_episodes", lambda *a: fresh[:-1])  # another dt: a miss
    assert len(gpt_train.cached_tokenize(tok, tmp_path / "tok" / "final", eps, 4, cache)) == len(fresh) - 1
    with pytest.raises(ValueError, match="--tokenizer DIR is required"):
        gpt_train.run(gpt_train.GPTTrainConfig(data=str(dataset)))


def test_topk_accuracy():
    logits = torch.zeros(1, 1, 8, 16)
    ids = torch.arange(8).view(1, 1, 8)
    logits[0, 0, torch.arange(8), ids[0, 0]] = 5.0
    acc = gpt_train.topk_accuracy(logits, ids, torch.ones(1, 1))
    assert acc["top1"] == 1.0


def test_instruct_success_trains_failed_episodes_without_instruction():
    ok, failed = fake_episode(seed=0), fake_episode(seed=1, policy="random")
    failed.successes[:] = False
    ids = [np.zeros((len(ep.frames) - 1, 8), np.int16) for ep in (ok, failed)]
    every = gpt_train.TokenizedClips([ok, failed], ids, dt=2, steps=2)
    assert set(every.get(list(range(len(every))))["instructions"]) == {"reach the goal position"}
    clips = gpt_train.TokenizedClips([ok, failed], ids, dt=2, steps=2, instruct="success")
    by_episode = {}
    for j, (e, _) in enumerate(clips.index):
        by_episode.setdefault(e, set()).add(clips.get([j])["instructions"][0])
    assert by_episode == {0: {"reach the goal position"}, 1: {gpt_train.NULL_INSTRUCTION}}
    with pytest.raises(ValueError, match="unknown instruct 'failed'.*'all', 'success'"):
        gpt_train.TokenizedClips([ok], ids[:1], dt=2, steps=2, instruct="failed")
    with pytest.raises(ValueError, match="unknown instruct 'x'"):
        gpt_train.GPTTrainConfig(instruct="x")


def test_paraphrases_replace_instructions_at_the_given_rate(tmp_path):
    table = gpt_train.load_paraphrases("paraphrases/metaworld")
    from moto_rl.envs.registry import METAWORLD_INSTRUCTIONS

    assert set(table) == set(METAWORLD_INSTRUCTIONS.values())  # one entry per task, keyed canonically
    g = torch.Generator().manual_seed(0)
    texts = ["open the drawer", gpt_train.NULL_INSTRUCTION, "not in the table"] * 400
    out = gpt_train.paraphrase(texts, table, 0.5, g)
    drawer = [o for t, o in zip(texts, out) if t == "open the drawer"]
    changed = sum(o != "open the drawer" for o in drawer) / len(drawer)
    assert 0.4 < changed < 0.6 and set(drawer) <= {"open the drawer", *table["open the drawer"]}
    assert all(o == t for t, o in zip(texts, out) if t != "open the drawer")  # null and unknown kept
    assert gpt_train.paraphrase(texts, table, 0.0, g) == texts
    bad = tmp_path / "bad.yaml"
    bad.write_text("open the drawer: []\n")
    with pytest.raises(ValueError, match="'open the drawer' needs a non-empty list"):
        gpt_train.load_paraphrases(str(bad))
    with pytest.raises(ValueError, match="config preset 'paraphrases/nope' not found"):
        gpt_train.load_paraphrases("paraphrases/nope")
    with pytest.raises(ValueError, match="paraphrase_prob must be in"):
        gpt_train.GPTTrainConfig(paraphrase_prob=1.5)


def test_instruct_success_refuses_data_without_successes(dataset, tmp_path):
    tokenizer_train.run(tok_cfg(dataset, tmp_path / "tok", steps=2))
    root = tmp_path / "failures"
    for s in range(4):
        ep = moving_episode(s)
        ep.successes[:] = False
        write_episode(episode_path(root, "reach", "random", s), ep)
    cfg = gpt_train.GPTTrainConfig(data=str(root), tokenizer=str(tmp_path / "tok" / "final"), dt=2,
                                   heldout_fraction=0.2, instruct="success",
                                   train=TrainerConfig(out=str(tmp_path / "gpt"), steps=1, progress=False))
    with pytest.raises(ValueError, match="leaves no training episode with an instruction"):
        gpt_train.run(cfg)
