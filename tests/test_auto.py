"""remac.preset=auto: the selection rule, the candidate list's checks, and the whole
selection end to end at tiny sizes (train, validate, choose, report, resume)."""

from __future__ import annotations

import json

import pytest

from remac_ft.auto.candidates import FINETUNES, check_finetunes, choose


def test_rule_keeps_the_best_mean_that_never_falls_below_naive():
    table = {
        "naive": {0: 0.90, 4: 0.40},
        "a2c2": {0: 0.91, 4: 0.60},  # mean 0.755, eligible
        "paper": {0: 0.60, 4: 1.00},  # mean 0.80 but 0.30 below naive at d = 0: never chosen
        "best": {0: 0.885, 4: 0.70},  # mean 0.7925, 0.015 below naive at d = 0: within the tolerance
    }
    winner, rows = choose(table, 0.02)
    assert winner == "best"
    by = {r["candidate"]: r for r in rows}
    assert not by["paper"]["eligible"] and by["best"]["eligible"] and by["best"]["chosen"]
    assert by["paper"]["worst_vs_naive"] == pytest.approx(-0.30)
    assert choose(table, 0.01)[0] == "a2c2"  # a tighter tolerance rules best out
    assert choose({"naive": {0: 0.5}, "x": {0: 0.5}})[0] == "naive"  # ties: the earlier (cheaper) one
    assert choose({"naive": {0: 0.5}, "x": {0: 0.1}})[0] == "naive"  # nothing beats doing nothing


def test_candidate_list_names_official_and_a_missing_preset_is_a_clear_error():
    assert FINETUNES["official"].preset == "official"
    with pytest.raises(ValueError, match=r"remac.preset=official .*auto.finetunes=base,paper"):
        check_finetunes(["base", "paper", "official"], ("paper", "best"))
    assert [f.name for f in check_finetunes(["base", "official"], ("paper", "best", "official"))] == ["base", "official"]
    with pytest.raises(ValueError, match="must include base"):
        check_finetunes(["paper"], ("paper",))
    from remac_ft.config.loader import ConfigError, load_config

    with pytest.raises(ConfigError, match="unknown finetune 'nope'"):
        load_config(["recipe=flow_transfer_cube_dyn", "remac.preset=auto", "auto.finetunes=base,nope"], command="fit")


@pytest.fixture(scope="module")
def dyn_demos(tmp_path_factory):
    """Two demonstrations of the delay-sensitive variant (the moving cube) the recipe trains on."""
    from remac_ft.data.generate import GenerateSpec, generate

    out = tmp_path_factory.mktemp("dyn") / "tcm"
    generate(GenerateSpec(task="transfer_cube_moving", episodes=2, seed=0, workers=1, strategies=("ref",)), out,
             progress=False)
    return out


def test_each_candidate_resolves_its_own_preset_over_the_recipe(tmp_path):
    from remac_ft.auto.run import _candidate_cfg
    from remac_ft.config.loader import load_config

    cfg = load_config(["recipe=flow_transfer_cube_dyn", "remac.preset=auto", "auto.finetunes=base,lora,best,ttrtc",
                       "remac.train.max_steps=7"], command="fit")
    lora = _candidate_cfg(cfg, FINETUNES["lora"], tmp_path / "lora")
    assert (lora.remac.curriculum, lora.remac.delta_loss, lora.remac.prefix_mask) == (False, False, False)
    assert lora.remac.train.max_steps == 7 and lora.run_dir == str(tmp_path / "lora")  # the recipe's other keys stay
    best = _candidate_cfg(cfg, FINETUNES["best"], tmp_path / "best")
    assert best.sampling.init == "noise" and best.remac.prefix_time == "clean" and best.remac.curriculum
    ttrtc = _candidate_cfg(cfg, FINETUNES["ttrtc"], tmp_path / "t")
    assert ttrtc.remac.method == "ttrtc" and ttrtc.remac.prefix_time == "clean"
    gated = _candidate_cfg(cfg, FINETUNES["vlash_gated"], tmp_path / "v")
    assert gated.remac.method == "vlash" and gated.eval.vlash_from == 2 and gated.remac.train.max_steps == 7


def test_auto_selects_writes_select_json_and_resumes(dyn_demos, tmp_path, capsys):
    from remac_ft.config.loader import load_config
    from remac_ft.remac.fit import run_fit

    args = ["recipe=flow_transfer_cube_dyn", "smoke=true", f"data.dir={dyn_demos}", f"run_dir={tmp_path}",
            "logger=none", "data.episodes=2", "pretrain.max_steps=4", "remac.train.max_steps=3",
            "a2c2.train.max_steps=3", "remac.preset=auto", "auto.finetunes=base,ttrtc,vlash_gated",
            "eval.delays=0,2", "eval.horizons=4", "task.episode_len=20"]
    run_fit(load_config(args, command="fit"))
    sel = json.loads((tmp_path / "select.json").read_text())
    assert sel["candidates"] == ["naive", "a2c2", "ttrtc", "ttrtc+a2c2", "vlash_gated"]
    # VLASH's candidate: its finetune, no head, evaluated with the gate
    assert (tmp_path / "auto" / "vlash_gated" / "vlash" / "config.json").exists()
    assert not (tmp_path / "auto" / "vlash_gated" / "a2c2").exists()
    vres = json.loads((tmp_path / "auto" / "vlash_gated" / "eval_validation" / "results.json").read_text())
    assert vres["config"]["vlash_from"] == 2
    assert sel["winner"]["candidate"] in sel["candidates"] and sel["validation_seed"] != sel["test_seed"]
    assert sum(r["chosen"] for r in sel["validation"]) == 1
    assert set(sel["test"]["naive"]) == {"0", "2"}
    assert (tmp_path / "auto" / "ttrtc" / "ttrtc" / "config.json").exists()
    assert (tmp_path / "auto" / "ttrtc" / "a2c2" / "ttrtc" / "config.json").exists()  # the head on its chunks
    assert (tmp_path / "auto" / "base" / "a2c2" / "base" / "config.json").exists()
    marker = tmp_path / "auto" / "ttrtc" / "validation.json"
    stamp = marker.stat().st_mtime_ns
    capsys.readouterr()
    run_fit(load_config(args, command="fit"))  # resumes: every candidate already validated
    assert "ttrtc already validated" in capsys.readouterr().out and marker.stat().st_mtime_ns == stamp
    assert json.loads((tmp_path / "select.json").read_text())["winner"] == sel["winner"]
