"""`pretrain` on a dataset directory holding a corrupt episode says so and replaces it."""

from __future__ import annotations

from remac_ft.config.loader import load_config
from remac_ft.data.episodes import episode_files, read_episode
from remac_ft.training.common import ensure_dataset


def test_corrupt_episode_is_named_and_replaced(tmp_path, capsys):
    d = tmp_path / "tc"
    d.mkdir()
    (d / "episode_0.hdf5").write_bytes(b"not an hdf5 file")
    cfg = load_config(["recipe=flow_transfer_cube", f"data.dir={d}", "data.episodes=1", "data.workers=1"],
                      command="pretrain")
    assert ensure_dataset(cfg) == d
    out = capsys.readouterr().out
    assert f"{d / 'episode_0.hdf5'} is unreadable" in out and "generating a replacement" in out
    assert "has 0 of 1 episodes" in out  # the unreadable file is not counted as an episode
    assert (d / "episode_0.hdf5.unreadable").read_bytes() == b"not an hdf5 file"  # kept aside, not deleted
    assert [f.name for f in episode_files(d)] == ["episode_0.hdf5"]
    assert len(read_episode(d / "episode_0.hdf5")) == 400
