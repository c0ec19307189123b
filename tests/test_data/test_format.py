import numpy as np
import pytest

from moto_rl.data import Episode, EpisodeError, episode_path, read_episode, read_meta, write_episode
from moto_rl.data.dataset import ClipDataset, FramePairDataset, collate_clips, load_episodes


def fake_episode(length=12, frame_step=2, size=16, seed=0, task="reach", policy="expert"):
    rng = np.random.default_rng(seed)
    n = length // frame_step + 1
    return Episode(
        frames=rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
        frame_index=np.arange(n, dtype=np.int32) * frame_step,
        actions=rng.normal(size=(length, 4)).astype(np.float32),
        rewards=rng.normal(size=length).astype(np.float32),
        successes=np.arange(length) >= length - 2,
        states=rng.normal(size=(length + 1, 39)).astype(np.float32),
        meta={"task": task, "policy": policy, "seed": seed, "frame_step": frame_step,
              "instruction": "reach the goal position"})


def test_round_trip_is_exact(tmp_path):
    ep = fake_episode()
    path = write_episode(episode_path(tmp_path, "reach", "expert", 3), ep)
    assert path == tmp_path / "reach" / "expert" / "000003.npz"
    back = read_episode(path)
    for k in ("frames", "frame_index", "actions", "rewards", "successes", "states"):
        np.testing.assert_array_equal(getattr(back, k), getattr(ep, k))
    assert back.meta["instruction"] == "reach the goal position"
    assert back.success and back.length == 12
    assert read_meta(path)["success"] is True
    assert not list(tmp_path.rglob("*.tmp"))  # no temp files left behind


def test_bad_episode_arrays_are_rejected():
    ep = fake_episode()
    with pytest.raises(EpisodeError, match="uint8"):
        Episode(**{**ep.__dict__, "frames": ep.frames.astype(np.float32)})
    with pytest.raises(EpisodeError, match="inconsistent lengths"):
        Episode(**{**ep.__dict__, "rewards": ep.rewards[:-1]})


def test_corrupt_file_is_named_and_others_still_load(tmp_path, caplog):
    for s in range(3):
        write_episode(episode_path(tmp_path, "reach", "expert", s), fake_episode(seed=s))
    bad = episode_path(tmp_path, "reach", "expert", 1)
    bad.write_bytes(bad.read_bytes()[:300])  # truncate
    with pytest.raises(EpisodeError, match="000001.npz"):
        read_episode(bad)
    eps = load_episodes(tmp_path)
    assert len(eps) == 2 and "000001.npz" in caplog.text
    with pytest.raises(EpisodeError):
        load_episodes(tmp_path, strict=True)


def test_splits_are_disjoint_and_stable(tmp_path):
    for s in range(40):
        write_episode(episode_path(tmp_path, "reach", "expert", s), fake_episode(seed=s, length=4))
    train = {e.meta["seed"] for e in load_episodes(tmp_path, "train", heldout_fraction=0.25)}
    held = {e.meta["seed"] for e in load_episodes(tmp_path, "heldout", heldout_fraction=0.25)}
    assert train and held and not train & held and len(train | held) == 40
    assert held == {e.meta["seed"] for e in load_episodes(tmp_path, "heldout", heldout_fraction=0.25)}
    with pytest.raises(ValueError, match="unknown split"):
        load_episodes(tmp_path, "test")


def test_frame_pairs_and_clips():
    ep = fake_episode(length=12, frame_step=2)  # 7 frames
    pairs = FramePairDataset([ep], dt=4)
    assert len(pairs) == 5
    a, b = pairs[0]
    np.testing.assert_array_equal(b.numpy(), ep.frames[2])
    with pytest.raises(ValueError, match="multiple of the stored frame_step"):
        FramePairDataset([ep], dt=3)
    clips = ClipDataset([ep], dt=4, num_steps=3)
    c = clips[2]  # starts at frame 2: steps to frames 4, 6, then padding
    assert c.frames.shape == (4, 16, 16, 3) and c.actions.shape == (3, 4, 4)
    assert c.mask.tolist() == [1.0, 1.0, 0.0]
    np.testing.assert_array_equal(c.actions[0].numpy(), ep.actions[4:8])
    batch = collate_clips([clips[0], clips[1]])
    assert batch["frames"].shape == (2, 4, 16, 16, 3) and batch["instruction"][0].startswith("reach")
