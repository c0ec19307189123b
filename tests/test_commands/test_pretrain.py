"""The whole prior pipeline at smoke size, stage-by-stage resume, ranking on its output."""
import json

import numpy as np
import pytest

from moto_rl.config import load_config
from moto_rl.commands import pretrain as P
from moto_rl.data.dataset import load_episodes


@pytest.fixture(scope="module")
def smoke_prior(tmp_path_factory):
    out = tmp_path_factory.mktemp("pretrain")
    # first a smaller collection plan, as the shipped prior's recipe does (its tokenizer saw fewer
    # expert episodes than its Moto-GPT), stopping after the tokenizer
    cfg = load_config(P.PretrainConfig, "pretrain/smoke",
                      {"out": str(out), "stop_after": "tokenizer", "policies": "expert:1,random:1"})
    P.run(cfg)
    assert (out / "tokenizer" / "DONE").is_file() and not (out / "gpt").exists()
    assert len(load_episodes(out / "data", tasks=["reach"], policies=["expert"])) == 1
    stamp = (out / "tokenizer" / "DONE").stat().st_mtime_ns
    cfg = load_config(P.PretrainConfig, "pretrain/smoke", {"out": str(out)})
    prior_dir = P.run(cfg)
    assert (out / "tokenizer" / "DONE").stat().st_mtime_ns == stamp  # finished stages are skipped
    # ... but the changed plan (expert:2) collected the missing episodes, which Moto-GPT trained on
    assert len(load_episodes(out / "data", tasks=["reach"], policies=["expert"])) == 2
    assert json.loads((out / "collect" / "DONE").read_text())["policies"] == "expert:2,random:1"
    return out, prior_dir


def test_pipeline_holds_tasks_out(smoke_prior):
    out, prior_dir = smoke_prior
    info = json.loads((prior_dir / "prior.json").read_text())
    assert info["heldout_tasks"] == ["button-press"]
    tok_cfg = json.loads((out / "tokenizer" / "config.json").read_text())
    assert "button-press" not in tok_cfg["tasks"].split(",") and tok_cfg["exclude_tasks"] == "button-press"
    gpt_cfg = json.loads((out / "gpt" / "config.json").read_text())
    assert gpt_cfg["exclude_tasks"] == "button-press"
    assert set(info["checksums"]) == {"tokenizer/model.safetensors", "gpt/model.safetensors"}


def test_prior_loads_and_checks_checksums(smoke_prior, tmp_path):
    import shutil

    from moto_rl.prior import MotoPrior

    _, prior_dir = smoke_prior
    prior = MotoPrior.from_pretrained(prior_dir)
    assert prior.dt == 4 and prior.instruction("reach") == "reach the goal position"
    copy = tmp_path / "prior"
    shutil.copytree(prior_dir, copy)
    with open(copy / "gpt" / "model.safetensors", "r+b") as f:
        f.seek(-8, 2)
        f.write(b"\x00" * 8)
    with pytest.raises(ValueError, match="does not match its recorded checksum"):
        MotoPrior.from_pretrained(copy)


def test_rank_api_on_episodes_and_frames(smoke_prior):
    import moto_rl
    from moto_rl.ranking import score_trajectories

    out, prior_dir = smoke_prior
    eps = load_episodes(out / "data", tasks=["reach"])
    scores = moto_rl.rank(eps, task="reach", model=str(prior_dir))
    assert scores.shape == (len(eps),) and np.all(np.isfinite(scores))
    # env-rate frames give the same score as the episode they were stored in when frame_step divides dt
    frames = np.repeat(eps[0].frames, 2, axis=0)[: eps[0].length + 1]  # stored every 2 steps -> env rate
    detail = score_trajectories([frames, eps[0]], task="reach", model=str(prior_dir), score="conditional")
    np.testing.assert_allclose(detail[0].conditional, detail[1].conditional, rtol=1e-5)
    pmi = score_trajectories([eps[0]], task="reach", model=str(prior_dir), score="pmi")[0]
    assert pmi.score == pytest.approx(pmi.conditional.mean() - pmi.unconditional.mean(), abs=1e-6)
    # posterior: log p(instruction | motion) against every other task instruction the prior knows
    from moto_rl.ranking import get_prior, pair_log_likelihoods

    prior = get_prior(str(prior_dir))
    instr = prior.instruction("reach")
    others = sorted(set(prior.info.instructions.values()) - {instr})
    post = score_trajectories([eps[0]], task="reach", model=prior, score="posterior")[0]
    lls, _ = pair_log_likelihoods([eps[0]], [instr] + others, prior)[0]
    total = 8 * lls.sum(-1)
    assert others and post.score <= 0
    assert post.score == pytest.approx(total[0] - np.logaddexp.reduce(total), abs=1e-4)
    with pytest.raises(ValueError, match="must be uint8"):
        moto_rl.rank([frames.astype(np.float32)], task="reach", model=str(prior_dir))
    with pytest.raises(ValueError, match=r"shape \(T, 32, 32, 3\)"):
        moto_rl.rank([np.zeros((9, 64, 64, 3), np.uint8)], task="reach", model=str(prior_dir))
    with pytest.raises(ValueError, match="give an instruction or a task"):
        moto_rl.rank([frames], model=str(prior_dir))
    with pytest.raises(ValueError, match="unknown score"):
        moto_rl.rank([frames], task="reach", model=str(prior_dir), score="best")


def test_bad_pipeline_config():
    with pytest.raises(ValueError, match="unknown suite"):
        P.PretrainConfig(suite="atari")
    with pytest.raises(ValueError, match="policy:episodes"):
        P.PretrainConfig(policies="expert")


def test_dmc_pipeline_smoke(tmp_path):
    cfg = load_config(P.PretrainConfig, "pretrain/smoke",
                      {"suite": "dmc", "tasks": "cartpole-swingup,reacher-easy", "heldout_tasks": "reacher-easy",
                       "policies": "random:2,noisy-random:1", "out": str(tmp_path)})
    prior_dir = P.run(cfg)
    assert json.loads((prior_dir / "prior.json").read_text())["suite"] == "dmc"


def test_rank_cli_table_json_plot(smoke_prior, tmp_path, capsys):
    from moto_rl.cli import main

    out, prior_dir = smoke_prior
    np.save(tmp_path / "frames.npy", np.repeat(load_episodes(out / "data", tasks=["reach"])[0].frames, 2, axis=0))
    (tmp_path / "broken.npz").write_bytes(b"junk")
    assert main(["rank", str(tmp_path), "--task", "reach", "--model", str(prior_dir)]) == 0
    text = capsys.readouterr().out
    assert "frames.npy" in text and "rank" in text
    rows = json.loads((tmp_path / "scores.json").read_text())
    assert [r["name"] for r in rows] == ["frames.npy"]  # the broken file is skipped with a warning
    assert (tmp_path / "likelihood_curves.png").stat().st_size > 1000
