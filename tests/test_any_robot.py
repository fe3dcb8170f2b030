"""Your robot, your data (issue 31): corrupt or unfit v3 datasets are refused, `data info`
says so in its exit code, and task.name=dataset reads any robot's layout."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from robot_data import arm_episodes, write_v3  # noqa: E402

from remac_ft.cli import main  # noqa: E402
from remac_ft.config.loader import load_config  # noqa: E402
from remac_ft.data.dataset import load_episodes  # noqa: E402
from remac_ft.data.episodes import DatasetError  # noqa: E402


def task_kind(name):  # imported late, so the refusal tests also run (and fail) on a tree without it
    from remac_ft.tasks import task_kind as kind

    return kind(name)


def aloha_episodes(n=4, length=40, seed=0, qpos_only=False):
    """ALOHA-named features (14-D joints, a 7-D cube pose), smooth."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        t = np.arange(length + 1)[:, None] / 12.0
        q = (0.5 * np.sin(t + rng.uniform(0, 6, 14))).astype(np.float32)
        ep = {"observation.state": q[:-1], "action": q[1:]}
        if not qpos_only:
            ep["observation.velocity"] = np.diff(q, axis=0)
            ep["observation.environment_state"] = np.tile(rng.normal(size=7).astype(np.float32), (length, 1))
        out.append(ep)
    return out


@pytest.fixture(scope="module")
def aloha_v3(tmp_path_factory):
    return write_v3(tmp_path_factory.mktemp("aloha") / "v3", aloha_episodes(), fps=50, per_file=2,
                    compression="none", robot_type="aloha")


@pytest.fixture(scope="module")
def arm_v3(tmp_path_factory):
    return write_v3(tmp_path_factory.mktemp("arm") / "v3", arm_episodes(), fps=30, per_file=3)


def _copy(src, tmp_path, name):
    d = tmp_path / name
    shutil.copytree(src, d)
    return d


def _load_aloha(d):
    return load_episodes(d, "state", task="transfer_cube")


def test_the_hand_written_aloha_dataset_reads(aloha_v3):
    eps = _load_aloha(aloha_v3)
    assert len(eps.states) == 4 and eps.states[0].shape == (40, 35) and eps.actions[0].shape == (40, 14)


# ---------------------------------------------------------------------- refusals (each silent before)

def test_garbage_inside_a_data_file_with_its_footer_intact_is_refused(aloha_v3, tmp_path):
    d = _copy(aloha_v3, tmp_path, "garbage")
    path = d / "data/chunk-000/file-000.parquet"
    meta = pq.ParquetFile(path).metadata
    col = next(meta.row_group(0).column(i) for i in range(meta.num_columns)
               if meta.row_group(0).column(i).path_in_schema.startswith("action"))
    start = col.data_page_offset + col.total_compressed_size // 2  # inside the action values
    raw = bytearray(path.read_bytes())
    raw[start:start + 1024] = np.random.default_rng(1).bytes(1024)
    path.write_bytes(bytes(raw))
    assert pq.read_table(path).num_rows == 80  # the file still reads: only the values are garbage
    with pytest.raises(DatasetError, match=r"action of episode [01], frame \d+, dimension \d+ is .*(outside|not "
                                           r"finite|corrupt)"):
        _load_aloha(d)


def test_ragged_rows_are_refused_not_shifted(aloha_v3, tmp_path):
    d = _copy(aloha_v3, tmp_path, "ragged")
    path = d / "data/chunk-000/file-000.parquet"
    t = pq.read_table(path)
    rows = t.column("action").to_pylist()
    rows[0], rows[1] = rows[0][:13], rows[0][13:] + rows[1]  # 13 + 15 values where 14 + 14 belong
    t = t.set_column(t.schema.get_field_index("action"), "action", pa.array(rows, pa.list_(pa.float32())))
    pq.write_table(t, path)
    with pytest.raises(DatasetError, match=r"column 'action' row 0 holds 13 values where the feature has 14"):
        _load_aloha(d)


def test_from_to_indices_that_disagree_with_the_frames_are_refused(aloha_v3, tmp_path):
    d = _copy(aloha_v3, tmp_path, "fromto")
    path = d / "meta/episodes/chunk-000/file-000.parquet"
    m = pq.read_table(path).to_pydict()
    m["dataset_from_index"][1] += 3
    m["dataset_to_index"][1] += 3
    pq.write_table(pa.table(m), path)
    with pytest.raises(DatasetError, match=r"episode 1: its frames carry index 40..79 but meta/episodes says "
                                           r"dataset_from_index 43"):
        _load_aloha(d)
    m["dataset_to_index"][1] += 1  # 41 frames where the episode has 40
    pq.write_table(pa.table(m), path)
    with pytest.raises(DatasetError, match=r"\(41 frames\) but length 40"):
        _load_aloha(d)


def test_a_declared_video_whose_mp4_is_missing_is_refused_in_state_mode(tmp_path):
    d = write_v3(tmp_path / "novideo", aloha_episodes(n=2), fps=50, videos=("observation.images.top",))
    with pytest.raises(DatasetError, match=r"missing video of the declared camera 'observation.images.top'"):
        _load_aloha(d)


def test_fps_is_checked_against_the_task_and_adopted_by_the_generic_task(tmp_path):
    d = write_v3(tmp_path / "slow", aloha_episodes(n=3), fps=30)
    cfg = load_config(["recipe=flow_transfer_cube", f"data.dir={d}"])
    with pytest.raises(DatasetError, match=r"recorded at 30 fps but task transfer_cube runs at 50 Hz"):
        task_kind(cfg.task.name).load(cfg, d, (), (120, 160))
    assert main(["pretrain", "recipe=flow_transfer_cube", f"data.dir={d}", "smoke=true", "logger=none",
                 f"run_dir={tmp_path / 'r'}"]) == 1
    assert not (tmp_path / "r" / "base").exists()
    gen = load_config(["recipe=flow_dataset", f"data.dir={d}"])
    assert task_kind("dataset").layout(gen)["fps"] == 30.0


def test_an_empty_validation_split_is_warned(tmp_path):
    from remac_ft.training.pretrain import make_datamodule

    d = write_v3(tmp_path / "one", arm_episodes(n_episodes=1), fps=30)
    cfg = load_config(["recipe=flow_dataset", f"data.dir={d}", "data.keys.action=actions", "smoke=true"])
    with pytest.warns(UserWarning, match=r"1 episode leave no validation episode .*data.val_fraction=0"):
        dm = make_datamodule(cfg, cfg.pretrain)
    assert dm.val_set is None
    cfg0 = load_config(["recipe=flow_dataset", f"data.dir={d}", "data.keys.action=actions", "data.val_fraction=0"])
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # asked for no validation: no warning
        make_datamodule(cfg0, cfg0.pretrain)


def test_data_info_exit_codes(aloha_v3, arm_v3, tmp_path, capsys):
    assert main(["data", "info", f"path={aloha_v3}", "recipe=flow_transfer_cube"]) == 0
    assert "integrity: ok" in capsys.readouterr().out
    # corrupt: exit 1 whatever was asked
    d = _copy(aloha_v3, tmp_path, "bad")
    m = pq.read_table(d / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    m["dataset_from_index"][2] += 1
    pq.write_table(pa.table(m), d / "meta/episodes/chunk-000/file-000.parquet")
    assert main(["data", "info", f"path={d}"]) == 1
    assert "dataset_from_index" in capsys.readouterr().err
    # sound, but not of the recipe asked about: exit 1, naming the fix
    assert main(["data", "info", f"path={arm_v3}", "recipe=flow_transfer_cube"]) == 1
    assert "does not fit task=transfer_cube" in capsys.readouterr().err
    assert main(["data", "info", f"path={arm_v3}", "recipe=flow_dataset"]) == 1  # its action key is `actions`
    assert "data.keys.action" in capsys.readouterr().err
    assert main(["data", "info", f"path={arm_v3}", "recipe=flow_dataset", "data.keys.action=actions"]) == 0
    out = capsys.readouterr().out
    assert "split         5 train / 1 val" in out or "train /" in out


# ---------------------------------------------------------------------- task.name=dataset

def test_generic_task_maps_and_concatenates_keys(arm_v3):
    cfg = load_config(["recipe=flow_dataset", f"data.dir={arm_v3}", "data.keys.action=actions",
                       "data.keys.state=observation.state,actions"])
    eps, cams = task_kind("dataset").load(cfg, arm_v3, (), (120, 160))
    src = arm_episodes()
    assert cams == () and len(eps.states) == 6
    assert np.array_equal(eps.states[4], np.concatenate([src[4]["observation.state"], src[4]["actions"]], 1))
    assert np.array_equal(eps.actions[4], src[4]["actions"])
    lay = task_kind("dataset").layout(cfg)
    assert lay["state_dim"] == 12 and lay["action_dim"] == 6 and lay["fps"] == 30.0
    assert lay["state_names"][:2] == ["joint_0", "joint_1"]


def test_aloha_sim_layout_trains_with_task_obs_qpos_evaluates_in_the_simulator_and_scores_offline(tmp_path, capsys):
    """LeRobot's ALOHA-sim layout (observation.state + action only): the ALOHA recipe with
    task.obs=qpos trains and runs in MuJoCo; flow_dataset trains and scores offline."""
    d = write_v3(tmp_path / "sim", aloha_episodes(n=4, qpos_only=True), fps=50)
    with pytest.raises(DatasetError, match=r"set task.obs=qpos"):
        _load_aloha(d)
    assert load_episodes(d, "qpos", task="transfer_cube").states[0].shape == (40, 14)
    small = ["smoke=true", "logger=none", "delays=0", "horizons=4", "eval.episodes=1", "eval.num_envs=1",
             "task.episode_len=12", "pretrain.max_steps=10", "remac.train.max_steps=5"]
    run = tmp_path / "sim_run"
    assert main(["fit", "recipe=flow_transfer_cube", "task.obs=qpos", f"data.dir={d}", f"run_dir={run}", *small]) == 0
    res = json.loads((run / "eval_fit" / "results.json").read_text())
    assert res["task"]["obs"] == "qpos" and {c["method"] for c in res["cells"]} == {"naive", "remac"}
    assert all(c["episodes"] == 1 for c in res["cells"])
    off = tmp_path / "off_run"
    assert main(["fit", "recipe=flow_dataset", f"data.dir={d}", f"run_dir={off}", *small]) == 0
    assert json.loads((off / "base" / "config.json").read_text())["shape_meta"]["state_dim"] == 14
    assert (off / "score_fit" / "results.json").exists()


def test_fit_flow_dataset_on_a_six_dof_arm_trains_finetunes_scores_and_serves_its_layout(arm_v3, tmp_path):
    run = tmp_path / "run"
    rc = main(["fit", "recipe=flow_dataset", f"data.dir={arm_v3}", "data.keys.action=actions", "smoke=true",
               f"run_dir={run}", "logger=none", "delays=0,2", "horizons=4", "eval.offline_samples=2"])
    assert rc == 0
    res = json.loads((run / "score_fit" / "results.json").read_text())
    assert {(c["method"], c["delay"]) for c in res["cells"]} == {("naive", 0), ("naive", 2), ("remac", 0),
                                                                  ("remac", 2)}
    for c in res["cells"]:
        assert c["l1_rows"][:c["delay"]] == [None] * c["delay"] and c["l1"] > 0 and c["queries"] > 0
        # naive flow samples from noise; REMAC's A^0 = A_p (sampling.init=prefix) is deterministic
        assert (c["spread"] > 0) if c["method"] == "naive" else (c["spread"] == 0)
    cfg = json.loads((run / "base" / "config.json").read_text())
    assert cfg["layout"]["fps"] == 30.0 and cfg["layout"]["action_keys"] == ["actions"]
    assert cfg["shape_meta"]["state_dim"] == 6 and cfg["shape_meta"]["action_dim"] == 6
    assert main(["eval", f"ckpt={run}"]) == 1  # no simulator: eval says to use score
    assert main(["score", f"ckpt={run}", "methods=naive,te,rtc,sync,a2c2", "delays=1", "horizons=4",
                 f"out={tmp_path / 'sc'}", "samples=1"]) == 0
    sc = json.loads((tmp_path / "sc" / "results.json").read_text())
    assert [c["method"] for c in sc["cells"]] == ["naive", "te", "rtc"] and "sync" in sc["not_applicable"]
    assert "that tick's observation" in sc["not_applicable"]["a2c2"]  # said, not silently dropped
    assert (tmp_path / "sc" / "results.png").stat().st_size > 0
    pytest.importorskip("grpc")
    from remac_ft.deploy.server import load_served

    served = load_served(str(run), "remac")
    assert served.control_period_s == pytest.approx(1 / 30)
    assert served.state_layout == "dataset:observation.state(6)"
    assert main(["merge", f"ckpt={run}"]) == 0  # the merged checkpoint keeps the wire spec
    merged = load_served(str(run / "merged"), "remac")
    assert (merged.state_layout, merged.control_period_s) == (served.state_layout, served.control_period_s)
    # the runnable example: a fake 6-joint arm through RobotClient against the served run
    sys.path.insert(0, str(Path(__file__).parents[1] / "examples"))
    import own_robot

    out = own_robot.main(["--ckpt", str(run), "--ticks", "20"])
    assert out["commands"].shape == (20, 6) and np.isfinite(out["commands"]).all()
    assert len(out["summary"]["measured_delays"]) >= 1
    # a robot at another rate is refused at the handshake, naming the difference
    from remac_ft.deploy.client import Refused, RobotClient
    from remac_ft.deploy.server import PolicyServer

    server = PolicyServer(served, "127.0.0.1", 0)
    spec = own_robot.robot_spec()
    spec.control_period_s = 0.02
    client = RobotClient(server.address, spec, connect_timeout_s=10)
    try:
        with pytest.raises(Refused, match="control_period_s"):
            client.run(own_robot.FakeArm(), 5)
    finally:
        client.close()
        server.stop()


# ---------------------------------------------------------------------- the offline score itself

class _Oracle:
    """A strategy that answers from the recording itself (``lag`` steps late), and counts
    the prefix rows >= d that hold the recorded action of their own step (a leak)."""

    ensemble, method, schedule = False, "none", "async"

    def __init__(self, states, actions, P, lag=0):
        self.chunk_size, self.lag, self.actions = P, lag, actions
        self.where = {s.tobytes(): (e, t) for e, st in enumerate(states) for t, s in enumerate(st)}
        self.runner = type("R", (), {"device": "cpu"})()
        self.generator = None
        self.leaks = 0

    def reset(self, seed):
        pass

    def propose(self, obs, prefix, delays, horizon):
        out = []
        for j, s in enumerate(obs["state"]):
            e, t = self.where[s.tobytes()]
            a = self.actions[e]
            idx = np.clip(np.arange(t - self.lag, t - self.lag + self.chunk_size), 0, len(a) - 1)
            if prefix is not None:
                d = int(delays[j])
                for i in range(d, self.chunk_size):
                    if t + i < len(a) and np.array_equal(prefix[j, i], a[t + i]) and np.any(a[t + i]):
                        self.leaks += 1
            out.append(a[idx])
        return np.stack(out)


def test_score_cell_is_zero_for_the_recording_and_never_leaks_it():
    from remac_ft.execution.offline import score_cell

    src = arm_episodes(n_episodes=2, length=40)
    states = [e["observation.state"] for e in src]
    actions = [e["actions"] for e in src]
    scale = np.ones(6, np.float32)
    perfect = _Oracle(states, actions, P=8)
    c = score_cell(perfect, states, actions, [None, None], 2, 4, scale=scale)
    assert c["l1"] == 0 and c["l1_exec"] == 0
    assert c["jump"] == pytest.approx(c["jump_recorded"]) and c["jump"] > 0
    assert c["queries"] == 2 * 9  # queries at t = 4, 8, .., 36 in each episode
    stale = _Oracle(states, actions, P=8, lag=3)  # a plan made 3 steps ago
    s = score_cell(stale, states, actions, [None, None], 2, 4, scale=scale)
    assert s["l1"] > 0.05 and s["jump"] > c["jump"]
    # its own previous chunk fills A_p's rows d..P-h-1: never the recorded actions it is scored on
    assert stale.leaks == 0


def test_generic_task_reads_hdf5_episodes_and_cameras_of_a_v3_export(tmp_path):
    from remac_ft.data.episodes import Episode, write_episode
    from remac_ft.data.lerobot.writer import export_lerobot

    src = tmp_path / "h5"
    src.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        n = 12
        img = np.broadcast_to((np.arange(48) * 5)[None, None, :, None], (n, 32, 48, 3)).astype(np.uint8)
        write_episode(src / f"episode_{i}.hdf5", Episode(
            action=rng.normal(size=(n, 14)).astype(np.float32), qpos=rng.normal(size=(n, 14)).astype(np.float32),
            qvel=np.zeros((n, 14), np.float32), images={"top": img}, attrs={"dt": 0.02, "seed": i}))
    cfg = load_config(["recipe=flow_dataset", f"data.dir={src}", "task.obs=pixels"])
    eps, cams = task_kind("dataset").load(cfg, src, (), None)
    assert cams == ("top",) and eps.states[0].shape == (12, 14) and eps.images[0].shape == (12, 1, 32, 48, 3)
    assert task_kind("dataset").layout(cfg)["fps"] == 50.0
    v3 = tmp_path / "v3"
    export_lerobot(src, v3)
    cfg = load_config(["recipe=flow_dataset", f"data.dir={v3}", "task.obs=pixels"])
    eps3, cams3 = task_kind("dataset").load(cfg, v3, (), (32, 48))
    assert cams3 == ("top",) and np.array_equal(eps3.actions[2], eps.actions[2])
    assert np.abs(eps3.images[1].astype(int) - eps.images[1].astype(int)).mean() < 8  # AV1 round trip
    # a non-finite value in an HDF5 episode is refused, naming episode and frame
    import h5py

    with h5py.File(src / "episode_1.hdf5", "r+") as f:
        f["action"][5, 3] = np.nan
    with pytest.raises(DatasetError, match=r"action of episode 1, frame 5, dimension 3 is nan"):
        task_kind("dataset").load(load_config(["recipe=flow_dataset", f"data.dir={src}"]), src, (), None)


@pytest.mark.parametrize("policy, methods", [("act", "naive,te"), ("diffusion", "naive,bid")])
def test_act_and_diffusion_train_on_a_dataset_and_score(arm_v3, tmp_path, policy, methods):
    run = tmp_path / policy
    assert main(["pretrain", f"recipe={policy}_dataset", f"data.dir={arm_v3}", "data.keys.action=actions",
                 "smoke=true", "pretrain.max_steps=4", "logger=none", f"run_dir={run}"]) == 0
    assert main(["score", f"ckpt={run}", f"methods={methods}", "delays=2", "horizons=4", "samples=2",
                 f"out={run / 'sc'}"]) == 0
    cells = json.loads((run / "sc" / "results.json").read_text())["cells"]
    assert [c["method"] for c in cells] == methods.split(",")
    assert all(c["l1"] > 0 and c["jump"] is not None for c in cells)
    if policy == "act":  # deterministic (z = 0): no spread over samples
        assert all(c["spread"] == 0 for c in cells)


def test_the_aloha_rate_copy_matches_gym_aloha():
    from gym_aloha.constants import DT

    from remac_ft.tasks import ALOHA_FPS

    assert ALOHA_FPS == pytest.approx(1.0 / DT)
