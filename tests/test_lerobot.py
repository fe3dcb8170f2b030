"""LeRobotDataset v3: export of HDF5 episodes, reading back, the layout LeRobot documents, errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from safetensors.torch import load_file

from remac_ft.cli import main
from remac_ft.data.dataset import ChunkDataModule, dataset_format, load_episodes
from remac_ft.data.episodes import DatasetError, Episode, episode_files, read_episode, write_episode
from remac_ft.data.lerobot import layout as L
from remac_ft.data.lerobot.reader import read_lerobot
from remac_ft.data.lerobot.writer import export_lerobot


def _episodes(out, lengths, env_dim=7, images=None, seed0=100):
    out.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i, n in enumerate(lengths):
        ep = Episode(action=rng.normal(size=(n, 14)).astype(np.float32),
                     qpos=rng.normal(size=(n, 14)).astype(np.float32),
                     qvel=rng.normal(size=(n, 14)).astype(np.float32),
                     env_state=rng.normal(size=(n, env_dim)).astype(np.float32),
                     reward=rng.integers(0, 5, n).astype(np.float32),
                     images={} if images is None else {"top": images(i, n)},
                     attrs={"task": "transfer_cube", "seed": seed0 + i, "dt": 0.02,
                            "obs_mode": "pixels" if images else "state"})
        write_episode(out / f"episode_{i}.hdf5", ep)
    return out


def _frames(i, n, h=32, w=48):
    """Smooth moving colour gradients (what a codec keeps well)."""
    yy, xx = np.mgrid[:h, :w].astype(np.float64)
    t = np.arange(n)[:, None, None]
    r = 128 + 100 * np.sin((xx[None] + 2 * t) / 9.0 + i)
    g = 128 + 100 * np.cos((yy[None] - t) / 7.0)
    b = np.broadcast_to(64 + 2 * xx[None] + 0 * t, r.shape)
    return np.stack([r, g, b], -1).clip(0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def state_export(tmp_path_factory):
    root = tmp_path_factory.mktemp("lr")
    src = _episodes(root / "hdf5", [30, 25, 41, 18])
    info = export_lerobot(src, root / "v3")
    return src, root / "v3", info


@pytest.fixture(scope="module")
def pixel_export(tmp_path_factory):
    root = tmp_path_factory.mktemp("lrpix")
    src = _episodes(root / "hdf5", [20, 14], images=_frames)
    export_lerobot(src, root / "v3")
    return src, root / "v3"


def test_roundtrip_states_and_actions_exact(state_export):
    src, v3, info = state_export
    assert dataset_format(v3) == "lerobot" and dataset_format(src) == "hdf5"
    eps, _, _ = read_lerobot(v3, "state", task="transfer_cube")
    files = episode_files(src)
    assert len(eps) == len(files) == info["total_episodes"] == 4
    for ep, f in zip(eps, files):
        ref = read_episode(f, load_images=False)
        for k in ("action", "qpos", "qvel", "env_state", "reward"):
            assert np.array_equal(getattr(ep, k), getattr(ref, k)), k
        assert ep.attrs["seed"] == ref.attrs["seed"] and ep.attrs["task"] == "transfer_cube"
    # the same split, normalization and chunks as the HDF5 original
    a = ChunkDataModule(src, "state", 8, 4, val_fraction=0.25, split_seed=1)
    b = ChunkDataModule(v3, "state", 8, 4, val_fraction=0.25, split_seed=1, task="transfer_cube")
    assert b.format == "lerobot" and (a.train_idx, a.val_idx) == (b.train_idx, b.val_idx)
    assert all(torch.equal(a.stats[k], b.stats[k]) for k in a.stats)
    assert a.data_seeds == b.data_seeds == [100, 101, 102, 103]
    ia, ib = a.train_set[len(a.train_set) - 2], b.train_set[len(b.train_set) - 2]
    assert torch.equal(ia["state"], ib["state"]) and torch.equal(ia["actions"], ib["actions"])
    assert ib["is_pad"].tolist() == [False] * 2 + [True] * 6
    nv = load_episodes(v3, "state_noqvel", task="transfer_cube")
    assert nv.states[0].shape[1] == 21


def test_info_and_parquet_schemas_follow_the_v3_layout(state_export, pixel_export):
    _, v3, info = state_export
    on_disk = json.loads((v3 / "meta/info.json").read_text())
    assert on_disk == info
    for key in ("codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
                "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path",
                "features"):
        assert key in info, key
    assert info["codebase_version"] == "v3.0" and info["fps"] == 50 and info["total_frames"] == 30 + 25 + 41 + 18
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] is None and info["splits"] == {"train": "0:4"}
    f = info["features"]
    assert f["observation.state"] == {"dtype": "float32", "shape": [14], "names": L.MOTORS}
    assert f["action"]["shape"] == [14] and f["observation.environment_state"]["shape"] == [7]
    assert f["observation.velocity"]["dtype"] == "float32"
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert f[k]["shape"] == [1] and f[k]["dtype"] == ("float32" if k == "timestamp" else "int64")

    data = pq.read_table(v3 / "data/chunk-000/file-000.parquet")
    s = data.schema
    assert s.field("observation.state").type == pa.list_(pa.float32(), 14)
    assert s.field("observation.environment_state").type == pa.list_(pa.float32(), 7)
    assert s.field("action").type == pa.list_(pa.float32(), 14)
    assert s.field("timestamp").type == pa.float32() and s.field("next.reward").type == pa.float32()
    assert all(s.field(k).type == pa.int64() for k in ("frame_index", "episode_index", "index", "task_index"))
    assert data.column("index").to_pylist() == list(range(114))
    np.testing.assert_allclose(data.column("timestamp").to_numpy()[30:32], [0.0, 0.02], atol=1e-7)

    eps = pq.read_table(v3 / "meta/episodes/chunk-000/file-000.parquet")
    assert eps.column("dataset_from_index").to_pylist() == [0, 30, 55, 96]
    assert eps.column("dataset_to_index").to_pylist() == [30, 55, 96, 114]
    assert eps.column("length").to_pylist() == [30, 25, 41, 18]
    for k in ("episode_index", "data/chunk_index", "data/file_index", "meta/episodes/chunk_index",
              "meta/episodes/file_index"):
        assert eps.schema.field(k).type == pa.int64(), k
    assert eps.schema.field("tasks").type == pa.list_(pa.string())
    assert "stats/action/mean" in eps.column_names and "stats/observation.state/q99" in eps.column_names
    tasks = pq.read_table(v3 / "meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == [L.TASK_TEXT["transfer_cube"]]
    assert tasks.column("task_index").to_pylist() == [0]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]  # pandas' index
    stats = json.loads((v3 / "meta/stats.json").read_text())
    assert set(stats["action"]) >= {"min", "max", "mean", "std", "count"} and stats["action"]["count"] == [114]

    _, pv3 = pixel_export
    pinfo = json.loads((pv3 / "meta/info.json").read_text())
    top = pinfo["features"]["observation.images.top"]
    assert top["dtype"] == "video" and top["shape"] == [32, 48, 3] and top["names"] == ["height", "width", "channels"]
    assert top["info"]["video.fps"] == 50 and top["info"]["video.height"] == 32 and top["info"]["video.codec"] == "av1"
    assert pinfo["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    assert (pv3 / "videos/observation.images.top/chunk-000/file-000.mp4").is_file()
    peps = pq.read_table(pv3 / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert peps["videos/observation.images.top/from_timestamp"] == [0.0, 0.4]
    assert peps["videos/observation.images.top/to_timestamp"] == [0.4, pytest.approx(0.68)]
    assert len(pstats := json.loads((pv3 / "meta/stats.json").read_text())["observation.images.top"]["mean"]) == 3
    assert np.asarray(pstats).shape == (3, 1, 1)
    assert not [p for p in pv3.parent.iterdir() if ".tmp-" in p.name]


def test_images_roundtrip_within_codec_tolerance(pixel_export):
    src, v3 = pixel_export
    eps, _, _ = read_lerobot(v3, "pixels", ("top",), image_size=(32, 48), task="transfer_cube")
    for ep, f in zip(eps, episode_files(src)):
        ref = read_episode(f)
        assert np.array_equal(ep.qpos, ref.qpos) and np.array_equal(ep.action, ref.action)
        got, want = ep.images["top"].astype(np.float64), ref.images["top"].astype(np.float64)
        assert got.shape == want.shape
        mse = ((got - want) ** 2).mean()
        assert 10 * np.log10(255.0 ** 2 / mse) > 30, "PSNR below 30 dB"  # AV1 at LeRobot's crf 30
        # frames are not shifted: each decoded frame is nearest its own original
        err = np.abs(got[:, None] - want[None]).mean(axis=(2, 3, 4))
        assert (err.argmin(axis=1) == np.arange(len(got))).all()
    dm = ChunkDataModule(v3, "pixels", 4, 2, cameras=("top",), image_size=(16, 24), val_fraction=0.0)
    assert dm.shape_meta.image_size == (16, 24) and dm.train_set[0]["images"].shape == (1, 3, 16, 24)


def test_pretrain_and_remac_on_an_exported_dataset(tmp_path):
    from remac_ft.config.loader import load_config
    from remac_ft.policies.normalize import compute_stats
    from remac_ft.remac.fit import run_finetune
    from remac_ft.training.pretrain import run_pretrain

    src = _episodes(tmp_path / "hdf5", [40, 36, 44])
    export_lerobot(src, tmp_path / "v3")
    run = tmp_path / "run"
    cfg = load_config(["recipe=flow_transfer_cube", "smoke=true", f"data.dir={tmp_path / 'v3'}", f"run_dir={run}",
                       "logger=none", "pretrain.max_steps=3", "remac.train.max_steps=2", "data.val_fraction=0.34",
                       "data.format=lerobot"], command="fit")
    run_pretrain(cfg)
    run_finetune(cfg)
    assert (run / "remac" / "adapter" / "adapter_model.safetensors").is_file()
    base = json.loads((run / "base" / "config.json").read_text())
    assert base["data_seeds"] == [100, 101, 102]
    # the normalization it trained with is the HDF5 original's training split
    stats = load_file(str(run / "base" / "stats.safetensors"))
    ref = ChunkDataModule(src, "state", 16, 4, val_fraction=0.34, split_seed=0).stats
    assert all(torch.equal(stats[k], ref[k]) for k in ref)
    eps = load_episodes(src, "state")
    assert not torch.equal(compute_stats(np.concatenate(eps.states), np.concatenate(eps.actions))["state_mean"],
                           stats["state_mean"])  # a split was made: not all-episode statistics


def test_recipe_layout_mismatch_names_both(state_export, tmp_path):
    _, v3, _ = state_export
    with pytest.raises(DatasetError, match=r"environment_state.*\[7\].*task insertion.*needs \[14\]"):
        load_episodes(v3, "state", task="insertion")
    noqvel = tmp_path / "noqvel"
    shutil.copytree(v3, noqvel)
    info = json.loads((noqvel / "meta/info.json").read_text())
    del info["features"]["observation.velocity"]
    (noqvel / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=r"task.obs=state .*needs the feature 'observation.velocity'"):
        load_episodes(noqvel, "state", task="transfer_cube")
    assert load_episodes(noqvel, "state_noqvel", task="transfer_cube").states[0].shape == (30, 21)
    with pytest.raises(DatasetError, match=r"camera 'top'.*has cameras none"):
        load_episodes(v3, "pixels", ("top",), task="transfer_cube")


def _broken(v3, tmp_path, name, fn):
    d = tmp_path / name
    shutil.copytree(v3, d)
    fn(d)
    return d


@pytest.mark.parametrize("name, breakage, message", [
    ("noinfo", lambda d: (d / "meta/info.json").unlink(), "meta/info.json is missing"),  # auto: meta/ present
    ("badjson", lambda d: (d / "meta/info.json").write_text("{\"fps\": 50, "), "corrupt JSON"),
    ("v21", lambda d: (d / "meta/info.json").write_text(json.dumps({"codebase_version": "v2.1", "fps": 50,
                                                                     "features": {}})), "convert_dataset_v21_to_v30"),
    ("noepisodes", lambda d: shutil.rmtree(d / "meta/episodes"), "no meta/episodes"),
    ("nodata", lambda d: (d / "data/chunk-000/file-000.parquet").unlink(), "missing data file"),
    ("truncated", lambda d: (d / "data/chunk-000/file-000.parquet").write_bytes(
        (d / "data/chunk-000/file-000.parquet").read_bytes()[:500]), "unreadable parquet"),
    ("short", lambda d: pq.write_table(pq.read_table(d / "data/chunk-000/file-000.parquet").slice(0, 100),
                                       d / "data/chunk-000/file-000.parquet"), "length 18; the dataset is incomplete"),
])
def test_corrupt_or_incomplete_dataset_is_a_clear_error(state_export, tmp_path, name, breakage, message, capsys):
    _, v3, _ = state_export
    d = _broken(v3, tmp_path, name, breakage)
    with pytest.raises(DatasetError, match=message):
        load_episodes(d, "state", fmt="lerobot", task="transfer_cube")
    # the CLI (data.format=auto, which must not take a broken v3 copy for an HDF5 directory to
    # generate into): exit 1, one error line, no traceback
    rc = main(["pretrain", "recipe=flow_transfer_cube", f"data.dir={d}", f"run_dir={tmp_path / 'run'}", "logger=none"])
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("error: ") and "Traceback" not in err


def test_missing_video_frames_are_an_error(pixel_export, tmp_path):
    _, v3 = pixel_export
    d = tmp_path / "cut"
    shutil.copytree(v3, d)
    t = pq.read_table(d / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    t["videos/observation.images.top/from_timestamp"][1] = 0.5  # points past the end of the video
    pq.write_table(pa.table(t), d / "meta/episodes/chunk-000/file-000.parquet")
    with pytest.raises(DatasetError, match="frames missing"):
        load_episodes(d, "pixels", ("top",), task="transfer_cube", image_size=(32, 48))


def test_cli_export_info_and_atomicity(state_export, tmp_path, capsys):
    src, _, _ = state_export
    out = tmp_path / "exp"
    assert main(["data", "export", "format=lerobot", f"path={src}", f"out={out}"]) == 0
    assert "exported 4 episodes (114 frames, 50 fps)" in capsys.readouterr().out
    digests = []
    for d in (src, out):
        assert main(["data", "info", f"path={d}", "data.val_fraction=0.25"]) == 0
        text = capsys.readouterr().out
        digests.append([ln for ln in text.splitlines() if "sha256" in ln])
    assert len(digests[0]) == 2 and digests[0] == digests[1]
    # an existing destination is refused; a failing export leaves nothing behind
    assert main(["data", "export", f"path={src}", f"out={out}"]) == 1
    assert "already exists" in capsys.readouterr().err
    assert main(["data", "export", f"path={src}", f"out={tmp_path / 'bad'}", "fps=30"]) == 1
    assert "contradicts" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exp"]
    assert main(["data", "export", f"path={src}"]) == 2  # no out=
    assert main(["data", "export", "format=parquet", f"path={src}", "out=x"]) == 2


def test_reads_episodes_spread_over_several_data_files(state_export, tmp_path):
    """As LeRobot writes past its file-size limit: episodes 2-3 in data/chunk-000/file-001."""
    src, v3, _ = state_export
    d = tmp_path / "split"
    shutil.copytree(v3, d)
    data = pq.read_table(d / "data/chunk-000/file-000.parquet")
    pq.write_table(data.slice(0, 55), d / "data/chunk-000/file-000.parquet")
    pq.write_table(data.slice(55), d / "data/chunk-000/file-001.parquet")
    eps = pq.read_table(d / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    eps["data/file_index"] = [0, 0, 1, 1]
    pq.write_table(pa.table(eps), d / "meta/episodes/chunk-000/file-000.parquet")
    got = load_episodes(d, "state", task="transfer_cube")
    want = load_episodes(src, "state")
    assert all(np.array_equal(a, b) for a, b in zip(got.states, want.states))
    assert all(np.array_equal(a, b) for a, b in zip(got.actions, want.actions))
    eps["data/file_index"] = [0, 0, 0, 1]  # episode 2 is not in file-000
    pq.write_table(pa.table(eps), d / "meta/episodes/chunk-000/file-000.parquet")
    with pytest.raises(DatasetError, match="episode 2 has 0 frames"):
        load_episodes(d, "state", task="transfer_cube")


def test_statistics_values_match_the_data_tables(state_export, pixel_export):
    """stats.json and the per-episode stats/ columns hold the values of the frames the data
    parquet holds (recomputed here with numpy from the table, not from our writer's inputs);
    the index features and a camera's pooled statistics too."""
    _, v3, _ = state_export
    data = pq.read_table(v3 / "data/chunk-000/file-000.parquet")
    stats = json.loads((v3 / "meta/stats.json").read_text())
    eps = pq.read_table(v3 / "meta/episodes/chunk-000/file-000.parquet")
    bounds = list(zip(eps.column("dataset_from_index").to_pylist(), eps.column("dataset_to_index").to_pylist()))
    for key in ("action", "observation.state", "observation.environment_state"):
        x = np.asarray(data.column(key).to_pylist(), dtype=np.float64)
        s = stats[key]
        for name, ref in (("min", x.min(0)), ("max", x.max(0)), ("mean", x.mean(0)), ("std", x.std(0))):
            np.testing.assert_allclose(s[name], ref, rtol=1e-6, atol=1e-7, err_msg=f"{key}/{name}")
        for q in (1, 10, 50, 90, 99):
            np.testing.assert_allclose(s[f"q{q:02d}"], np.quantile(x, q / 100, axis=0), rtol=1e-6, atol=1e-7)
        assert s["count"] == [len(x)]
        for i, (a, b) in enumerate(bounds):  # per-episode columns: that episode's frames only
            np.testing.assert_allclose(eps.column(f"stats/{key}/mean")[i].as_py(), x[a:b].mean(0), rtol=1e-6,
                                       atol=1e-7)
            np.testing.assert_allclose(eps.column(f"stats/{key}/max")[i].as_py(), x[a:b].max(0), rtol=1e-6)
    ts = data.column("timestamp").to_numpy().astype(np.float64)
    np.testing.assert_allclose(stats["timestamp"]["max"], [ts.max()], rtol=1e-6)
    np.testing.assert_allclose(stats["index"]["mean"], [np.arange(len(ts)).mean()])
    # a camera: count-weighted pooling of per-episode statistics equals the pooled moments
    src, pv3 = pixel_export
    cam = json.loads((pv3 / "meta/stats.json").read_text())["observation.images.top"]
    frames = [read_episode(p).images["top"] for p in episode_files(src)]
    px = [f.reshape(-1, 3).astype(np.float64) / 255.0 for f in frames]
    n = np.array([len(f) for f in frames], dtype=np.float64)
    means = np.stack([p.mean(0) for p in px])
    mean = (n[:, None] * means).sum(0) / n.sum()
    np.testing.assert_allclose(np.asarray(cam["mean"]).ravel(), mean, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(cam["max"]).ravel(), np.max([p.max(0) for p in px], 0), rtol=1e-6)
    assert cam["count"] == [int(n.sum())]
