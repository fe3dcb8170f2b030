"""Scripted demonstrations, ACT-layout HDF5 episodes and the chunk dataset."""

import json
import shutil

import h5py
import numpy as np
import pytest
import torch

from remac_ft.data.dataset import ChunkDataModule, split_episodes
from remac_ft.data.episodes import DatasetError, Episode, episode_files, read_episode, write_episode
from remac_ft.data.generate import GenerateSpec, generate
from remac_ft.data.scripted import quat_from_axis_angle, quat_mul
from remac_ft.seeds import data_seed, eval_seeds


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "transfer_cube"
    m = generate(GenerateSpec(task="transfer_cube", episodes=3, seed=0, workers=1), out, progress=False)
    return out, m


def test_generate_writes_act_layout_and_manifest(tiny_dataset):
    out, m = tiny_dataset
    files = episode_files(out)
    assert [f.name for f in files] == ["episode_0.hdf5", "episode_1.hdf5", "episode_2.hdf5"]
    assert len(m["kept"]) == 3 and len(m["tried"]) >= 3
    with h5py.File(files[0], "r") as f:
        assert f["action"].shape == (400, 14)
        assert f["observations/qpos"].shape == (400, 14)
        assert f["observations/qvel"].shape == (400, 14)
        assert f["observations/env_state"].shape == (400, 7)
        assert f.attrs["task"] == "transfer_cube" and f.attrs["dt"] == pytest.approx(0.02)
        assert f.attrs["seed"] == m["kept"][0]
        assert f["reward"][()].max() == 4  # only successful replays are kept
    assert json.loads((out / "manifest.json").read_text())["kept"] == m["kept"]
    assert not list(out.glob("*.tmp")) and not list(out.glob(".seed*"))


def test_generate_resumes_and_is_deterministic(tiny_dataset, tmp_path):
    src, m = tiny_dataset
    out = tmp_path / "resume"
    shutil.copytree(src, out)
    before = {f.name: f.stat().st_mtime_ns for f in episode_files(out)}
    m2 = generate(GenerateSpec(task="transfer_cube", episodes=4, seed=0, workers=1), out, progress=False)
    after = {f.name: f.stat().st_mtime_ns for f in episode_files(out)}
    assert all(after[k] == v for k, v in before.items())  # finished episodes kept, not rewritten
    assert len(after) == 4 and m2["kept"][:3] == m["kept"]
    # a fresh run with the same seed keeps the same seeds
    fresh = generate(GenerateSpec(task="transfer_cube", episodes=2, seed=0, workers=2), tmp_path / "x", progress=False)
    assert fresh["kept"] == m["kept"][:2]
    np.testing.assert_array_equal(read_episode(tmp_path / "x" / "episode_0.hdf5").action,
                                  read_episode(out / "episode_0.hdf5").action)


def test_generate_removes_staging_files_a_stopped_worker_left(tiny_dataset, tmp_path):
    """pool.terminate() can stop a worker inside write_episode: its ``.part`` and ``.part.tmp`` go."""
    src, m = tiny_dataset
    out = tmp_path / "stale"
    shutil.copytree(src, out)
    (out / ".seed16.hdf5.part").write_bytes(b"half")
    (out / ".seed17.hdf5.part.tmp").write_bytes(b"half")
    generate(GenerateSpec(task="transfer_cube", episodes=3, seed=0, workers=1), out, progress=False)
    assert not list(out.glob(".seed*"))
    assert [f.name for f in episode_files(out)] == ["episode_0.hdf5", "episode_1.hdf5", "episode_2.hdf5"]


def test_seed_ranges_disjoint():
    assert max(data_seed(19_999, 99_999), 0) < min(eval_seeds(0, 10))


def test_reads_an_act_recorded_episode(tmp_path):
    """ACT's own files: no env_state, no task attributes, images present."""
    p = tmp_path / "episode_0.hdf5"
    with h5py.File(p, "w") as f:
        f.attrs["sim"] = True
        f.create_dataset("action", data=np.zeros((5, 14)))
        obs = f.create_group("observations")
        obs.create_dataset("qpos", data=np.zeros((5, 14)))
        obs.create_dataset("qvel", data=np.zeros((5, 14)))
        obs.create_group("images").create_dataset("top", data=np.zeros((5, 8, 8, 3), np.uint8))
    ep = read_episode(p)
    assert ep.action.shape == (5, 14) and ep.images["top"].shape == (5, 8, 8, 3) and ep.env_state is None
    with pytest.raises(DatasetError, match="env_state"):
        ChunkDataModule(tmp_path, "state", 4, 2)
    dm = ChunkDataModule(tmp_path, "pixels", 4, 2, cameras=("top",))
    assert dm.shape_meta.state_dim == 14 and dm.train_set[0]["images"].shape == (1, 3, 8, 8)


def test_dataset_chunks_padding_and_normalization(tiny_dataset):
    out, _ = tiny_dataset
    dm = ChunkDataModule(out, "state", 8, 4, val_fraction=0.34, split_seed=0)
    assert len(dm.train_idx) == 2 and len(dm.val_idx) == 1
    assert dm.shape_meta.state_dim == 35
    item = dm.train_set[len(dm.train_set) - 3]  # t = T - 3 of the last train episode
    assert item["is_pad"].tolist() == [False] * 3 + [True] * 5
    assert torch.equal(item["actions"][3], item["actions"][7])  # padded with the last action
    # stats come from the training split only, and normalize it to zero mean
    acts = torch.cat(dm.train_set.actions)
    assert acts.mean(0).abs().max() < 1e-4
    first = dm.train_set[0]
    raw = read_episode(out / f"episode_{dm.train_idx[0]}.hdf5")
    np.testing.assert_allclose(first["actions"][0].numpy() * dm.stats["action_std"].numpy()
                               + dm.stats["action_mean"].numpy(), raw.action[0], rtol=1e-5, atol=1e-5)
    # state_noqvel reads the same recording and drops the velocity columns
    nv = ChunkDataModule(out, "state_noqvel", 8, 4, val_fraction=0.34, split_seed=0)
    assert nv.shape_meta.state_dim == 21
    np.testing.assert_allclose(nv.train_set.states[0], np.concatenate(
        [dm.train_set.states[0][:, :14], dm.train_set.states[0][:, 28:]], axis=1), rtol=0, atol=1e-6)


def test_split_is_by_episode_and_seeded():
    a = split_episodes(50, 0.1, seed=3)
    assert a == split_episodes(50, 0.1, seed=3)
    assert a != split_episodes(50, 0.1, seed=4)
    assert len(a[1]) == 5 and not set(a[0]) & set(a[1])


def test_dataset_errors_name_the_problem(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        ChunkDataModule(tmp_path / "missing", "state", 4, 2)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no episode"):
        ChunkDataModule(tmp_path / "empty", "state", 4, 2)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "episode_0.hdf5").write_bytes(b"not hdf5 at all")
    with pytest.raises(DatasetError, match="corrupt"):
        ChunkDataModule(bad, "state", 4, 2)
    wrong = tmp_path / "wrong"
    wrong.mkdir()
    write_episode(wrong / "episode_0.hdf5", Episode(np.zeros((6, 7), np.float32), np.zeros((6, 14), np.float32),
                                                   np.zeros((6, 14), np.float32), np.zeros((6, 7), np.float32)))
    with pytest.raises(DatasetError, match=r"expected \(T, 14\)"):
        ChunkDataModule(wrong, "state", 4, 2)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for i, n in enumerate((7, 14)):
        write_episode(mixed / f"episode_{i}.hdf5", Episode(np.zeros((6, 14), np.float32), np.zeros((6, 14), np.float32),
                                                          np.zeros((6, 14), np.float32), np.zeros((6, n), np.float32)))
    with pytest.raises(DatasetError, match="differs"):
        ChunkDataModule(mixed, "state", 4, 2)


def test_quaternion_helpers():
    q = quat_from_axis_angle([0, 0, 1], 90)
    np.testing.assert_allclose(quat_mul(q, q), quat_from_axis_angle([0, 0, 1], 180), atol=1e-12)
    np.testing.assert_allclose(quat_mul([1, 0, 0, 0], q), q)


def test_data_info_manifest_line_per_recorder():
    from remac_ft.data.summary import manifest_summary

    aloha = {"tried": [1, 2, 3], "kept": [1, 3], "scripted_success": [1, 3], "wall_time_s": 2.0}
    assert manifest_summary(aloha, []) == "manifest:  tried 3, kept 2, scripted successes 2, wall time 2.0 s"
    kinetix = {"level": "h17_unicycle", "episodes": 3, "recorded_now": 3, "solved_now": 1, "noise_std": 0.1,
               "checkpoints": [{"expert_seed": 0}, {"expert_seed": 1}, {"expert_seed": 1}], "wall_time_s": 1.0}
    line = manifest_summary(kinetix, [{"solved": True}, {"solved": False}, {"solved": True}])
    assert "tried" not in line and "3 episodes, all kept (solved 2 of 3)" in line
    assert "3 expert checkpoints from seeds [0, 1]" in line
    assert manifest_summary(None, []).startswith("manifest:  none")
