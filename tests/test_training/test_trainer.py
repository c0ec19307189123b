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


class _StubText:
    """A text encoder with fixed one-token features, for the negatives' similarity."""

    def __init__(self, vectors: dict[str, list[float]]):
        self.vectors = vectors
        self.calls = 0

    def encode(self, texts):
        self.calls += 1
        feats = torch.tensor([[self.vectors[t]] for t in texts])
        return feats, torch.ones(len(texts), 1, dtype=torch.long)


def test_instruction_negatives_prefer_the_nearest_other_instruction():
    stub = type("M", (), {"text_encoder": _StubText({"open the drawer": [1.0, 0.0, 0.0], "close the drawer": [0.8, 0.6, 0.0],
                                                     "press the button": [0.0, 0.6, 0.8]})})()
    train = ["open the drawer", "close the drawer", gpt_train.NULL_INSTRUCTION, "press the button", "open the drawer"]
    sharp = gpt_train.InstructionNegatives(train, temperature=0.05)
    assert sharp.texts == ["close the drawer", "open the drawer", "press the button"]  # null left out
    u = torch.rand(400, generator=torch.Generator().manual_seed(0))
    assert set(sharp.sample(stub, ["open the drawer"] * 400, u)) == {"close the drawer"}  # cos 0.8 vs 0
    press = sharp.sample(stub, ["press the button"] * 400, u)
    assert "press the button" not in press and press.count("close the drawer") / 400 > 0.99  # cos 0.36 vs 0
    assert sharp.nearest(stub, ["press the button", "close the drawer"]) == ["close the drawer", "open the drawer"]
    assert stub.text_encoder.calls == 1  # the instructions are encoded once per run, not per step
    flat = gpt_train.InstructionNegatives(train, temperature=100.0)
    share = flat.sample(stub, ["open the drawer"] * 400, u).count("close the drawer") / 400
    assert 0.4 < share < 0.6  # a high temperature: uniform over the others
    with pytest.raises(ValueError, match=r"at least two training instructions.*\['reach the goal position'\]"):
        gpt_train.InstructionNegatives(["reach the goal position", gpt_train.NULL_INSTRUCTION], 0.05)
    for bad, message in ((dict(instruction_contrast=-1.0), "instruction_contrast must be >= 0, got -1.0"),
                         (dict(contrast_margin=0.0), "contrast_margin must be > 0"),
                         (dict(contrast_temperature=0.0), "contrast_temperature must be > 0")):
        with pytest.raises(ValueError, match=message):
            gpt_train.GPTTrainConfig(**bad)


def test_clip_log_prob_is_the_masked_mean_per_token():
    logits = torch.randn(2, 3, 8, 16, generator=torch.Generator().manual_seed(0))
    ids = torch.randint(0, 16, (2, 3, 8), generator=torch.Generator().manual_seed(1))
    mask = torch.tensor([[1.0, 1.0, 1.0], [1.0, 0.0, 0.0]])
    lp = torch.log_softmax(logits, -1).gather(-1, ids.unsqueeze(-1)).squeeze(-1)
    want = torch.stack([lp[0].mean(), lp[1, 0].mean()])
    assert torch.allclose(gpt_train.clip_log_prob(logits, ids, mask), want, atol=1e-6)


def test_instruction_contrast_adds_a_hinge_that_reaches_the_weights():
    from moto_rl.models.gpt import MotoGPT, MotoGPTConfig
    from moto_rl.models.vision import VisionEncoderConfig

    torch.manual_seed(0)
    model = MotoGPT(MotoGPTConfig(n_layer=1, n_head=2, n_embd=32, sequence_length=3, act_pred=False,
                                  img_feat_dim=32, patch_feat_dim=32,
                                  vision=VisionEncoderConfig(image_size=32, patch_size=8, hidden_size=32,
                                                             num_layers=1))).eval()  # no dropout: passes compare
    eps = []
    for s in range(6):
        ep = fake_episode(length=12, size=32, seed=s, task="drawer-open" if s % 2 else "reach")
        ep.meta["instruction"] = "open the drawer" if s % 2 else "reach the goal position"
        eps.append(ep)
    rng = np.random.default_rng(0)
    clips = gpt_train.TokenizedClips(eps, [rng.integers(0, 128, (len(e.frames) - 1, 8)) for e in eps], dt=2, steps=3)

    def task(w):
        cfg = gpt_train.GPTTrainConfig(instruction_contrast=w, contrast_margin=5.0, instruction_dropout=0.3,
                                       eval_clips=12, train=TrainerConfig(batch_size=8))
        return gpt_train.GPTTask(cfg, clips, clips, torch.device("cpu"))

    on, off = task(1.0), task(0.0)
    b_on, b_on2 = on.batch(0, torch.Generator().manual_seed(3)), on.batch(0, torch.Generator().manual_seed(3))
    b_off = off.batch(0, torch.Generator().manual_seed(3))
    assert b_on["instructions"] == b_on2["instructions"] and torch.equal(b_on["contrast_u"], b_on2["contrast_u"])
    assert b_on["instructions"] == b_off["instructions"] and "contrast_u" not in b_off  # off: the old stream
    loss_on, m = on.loss(model, b_on)
    loss_off, m_off = off.loss(model, b_off)
    assert "contrast_hinge" not in m_off and np.isfinite(m["contrast_hinge"]) and m["contrast_hinge"] > 0
    assert float((loss_on - loss_off).detach()) == pytest.approx(m["contrast_hinge"], rel=1e-4)  # w = 1: the hinge itself
    (loss_on - loss_off).backward()
    grads = [p.grad for n, p in model.named_parameters() if p.grad is not None and "blocks" in n]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)  # the hinge trains the transformer
    ev = on.evaluate(model)
    assert 0.0 <= ev["contrast_acc"] <= 1.0 and "contrast_acc" not in off.evaluate(model)
