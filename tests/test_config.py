"""The configuration system: recipes, overrides, aliases, smoke mode and the checks."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from omegaconf import OmegaConf

from remac_ft.config import (
    SMOKE,
    ConfigError,
    available_recipes,
    check_async_pair,
    load_config,
    resolved_dict,
    save_resolved,
    valid_horizons,
)
from remac_ft.config.loader import recipe_description, suggest

REPO = Path(__file__).resolve().parents[1]
RECIPE_FILES = sorted(p.stem for p in (REPO / "recipes").glob("*.yaml"))
EXPECTED = {
    "act_transfer_cube", "flow_transfer_cube", "diffusion_transfer_cube", "act_insertion",
    "flow_insertion", "diffusion_insertion", "act_transfer_cube_pixels", "flow_transfer_cube_pixels",
}


def _policies_available() -> bool:
    try:
        from remac_ft.policies.registry import POLICY_REGISTRY, policy_class

        policy_class("act")
        return bool(POLICY_REGISTRY)
    except (ImportError, ValueError):
        return False


# ----------------------------------------------------------------------------- recipes

def test_expected_recipes_exist():
    assert EXPECTED <= set(RECIPE_FILES)
    assert set(available_recipes()) >= set(RECIPE_FILES)


@pytest.mark.parametrize("name", RECIPE_FILES)
def test_recipe_loads_and_validates(name):
    cfg = load_config([f"recipe={name}"])
    assert cfg.name == name
    assert cfg.run_dir == f"runs/{name}"
    path = available_recipes()[name]
    own_dir = (yaml.safe_load(path.read_text()).get("data") or {}).get("dir")  # variants name theirs
    assert cfg.data.dir == (own_dir or f"data/{cfg.task.name}_{cfg.task.obs}")
    assert OmegaConf.is_struct(cfg)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# ") and recipe_description(path)
    assert any("remac-ft" in ln and f"recipe={name}" in ln for ln in lines if ln.startswith("#"))


def test_recipe_contents_match_the_paper_cells():
    act = load_config(["recipe=act_transfer_cube"])
    assert (act.policy.type, act.policy.chunk_size, act.remac.q_max) == ("act", 20, 8)
    assert list(act.eval.horizons) == [12] and list(act.eval.delays) == [0, 2, 4, 6, 8]
    ins = load_config(["recipe=act_insertion"])
    assert (ins.task.name, ins.policy.chunk_size, ins.remac.q_max) == ("insertion", 40, 10)
    assert list(ins.eval.horizons) == [30] and list(ins.eval.delays) == [0, 5, 10]
    for name in ("flow_transfer_cube", "flow_insertion", "diffusion_transfer_cube"):
        c = load_config([f"recipe={name}"])
        assert c.policy.chunk_size == 16 and c.remac.q_max == 4
        assert list(c.eval.horizons) == [4, 8, 12] and list(c.eval.delays) == [0, 1, 2, 3, 4]
    pix = load_config(["recipe=flow_transfer_cube_pixels"])
    assert pix.task.obs == "pixels" and list(pix.task.cameras) == ["top"]
    assert list(pix.task.image_size) == [120, 160] and pix.trainer.accelerator == "auto"
    assert pix.data.dir == "data/transfer_cube_pixels"
    # both state modes train on the same state recordings
    nv = load_config(["recipe=act_transfer_cube", "obs=state_noqvel"])
    assert nv.task.obs == "state_noqvel" and nv.data.dir == "data/transfer_cube_state"


def test_unknown_recipe_lists_the_valid_ones():
    with pytest.raises(ConfigError) as e:
        load_config(["recipe=act_transfer_cub"])
    msg = str(e.value)
    assert "act_transfer_cub'" in msg and "did you mean act_transfer_cube" in msg
    for name in EXPECTED:
        assert name in msg


def test_recipe_by_path_and_env_dir(tmp_path, monkeypatch):
    p = tmp_path / "mine.yaml"
    p.write_text("# my recipe\npolicy: {type: flow, chunk_size: 8}\neval: {delays: [0, 1]}\n")
    cfg = load_config([f"recipe={p}"])
    assert cfg.name == "mine" and cfg.policy.type == "flow" and cfg.run_dir == "runs/mine"
    monkeypatch.setenv("REMAC_FT_RECIPES", str(tmp_path))
    monkeypatch.chdir(tmp_path)  # ./recipes absent: env dir, then the package's recipes/
    assert "mine" in available_recipes() and "act_transfer_cube" in available_recipes()
    assert load_config(["recipe=mine"]).policy.chunk_size == 8


def test_recipe_file_errors_name_the_key_and_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("pretrain:\n  max_step: 5\n")
    with pytest.raises(ConfigError, match=r"pretrain\.max_step'.*bad\.yaml.*pretrain\.max_steps"):
        load_config([f"recipe={p}"])
    p.write_text("pretrain:\n  max_steps: lots\n")
    with pytest.raises(ConfigError, match=r"pretrain\.max_steps expects int, got 'lots'"):
        load_config([f"recipe={p}"])


# ----------------------------------------------------------------------------- overrides

def test_overrides_apply_and_convert():
    cfg = load_config([
        "recipe=act_transfer_cube", "pretrain.max_steps=100", "pretrain.optim.lr=3e-4",
        "eval.methods=naive,te", "eval.delays=[0, 1, 2]", "eval.horizons=4,8", "data.dir=null",
        "remac.target_modules=[q, v]", "pretrain.ema=true", "trainer.devices=2",
    ])
    assert cfg.pretrain.max_steps == 100 and cfg.pretrain.optim.lr == pytest.approx(3e-4)
    assert list(cfg.eval.methods) == ["naive", "te"]
    assert list(cfg.eval.delays) == [0, 1, 2] and list(cfg.eval.horizons) == [4, 8]
    assert list(cfg.remac.target_modules) == ["q", "v"] and cfg.pretrain.ema is True
    assert cfg.trainer.devices == 2
    assert cfg.data.dir == "data/transfer_cube_state"  # null -> the derived default


def test_aliases():
    cfg = load_config(["task=insertion", "obs=pixels", "cameras=top,angle", "image_size=96x128",
                       "policy=flow", "methods=naive,rtc", "delays=0,1", "horizons=all",
                       "delay_model=noisy"])
    assert cfg.task.name == "insertion" and cfg.task.obs == "pixels"
    assert list(cfg.task.cameras) == ["top", "angle"] and list(cfg.task.image_size) == [96, 128]
    assert cfg.policy.type == "flow" and list(cfg.eval.methods) == ["naive", "rtc"]
    assert list(cfg.eval.delays) == [0, 1] and cfg.eval.horizons == "all"
    assert cfg.eval.delay_model == "noisy"
    assert load_config(["task.image_size=[60, 80]"]).task.image_size == [60, 80]


def test_command_dependent_aliases():
    g = load_config(["episodes=3", "seed=7", "workers=1"], command="data generate")
    assert (g.data.episodes, g.data.seed, g.data.workers, g.eval.episodes, g.seed) == (3, 7, 1, 50, 0)
    e = load_config(["episodes=4", "seed=2"], command="eval")
    assert (e.eval.episodes, e.eval.seed, e.data.episodes, e.seed) == (4, 2, 50, 0)
    assert load_config(["seed=5"], command="pretrain").seed == 5
    assert load_config(["path=/tmp/somewhere"], command="data info").data.dir == "/tmp/somewhere"
    with pytest.raises(ConfigError, match="ambiguous.*data.episodes.*eval.episodes"):
        load_config(["episodes=3"], command="pretrain")


def test_policy_type_change_keeps_the_chunk_size():
    cfg = load_config(["recipe=act_transfer_cube", "policy=flow"])
    assert cfg.policy.type == "flow" and cfg.policy.chunk_size == 20


def test_unknown_key_names_key_and_suggestion():
    with pytest.raises(ConfigError) as e:
        load_config(["recipe=act_transfer_cube", "pretrain.max_step=5"])
    assert "unknown key 'pretrain.max_step'; did you mean pretrain.max_steps" in str(e.value)
    with pytest.raises(ConfigError, match="evl.delays.*eval.delays"):
        load_config(["evl.delays=1"])
    assert suggest("max_step")[:2] == ["pretrain.max_steps", "remac.train.max_steps"]
    assert suggest("chunk_size") == ["policy.chunk_size"]
    with pytest.raises(ConfigError, match="section"):
        load_config(["pretrain=5"])
    with pytest.raises(ConfigError, match="key=value"):
        load_config(["pretrain.max_steps"])


@pytest.mark.parametrize("arg, msg", [
    ("pretrain.max_steps=abc", "pretrain.max_steps expects int, got 'abc'"),
    ("pretrain.optim.lr=fast", "pretrain.optim.lr expects float, got 'fast'"),
    ("smoke=maybe", "smoke expects bool, got 'maybe'"),
    ("eval.delays=0,x", "eval.delays expects a list of int"),
    ("eval.horizons=some", "eval.horizons expects 'all' or a list of int"),
    ("task.episode_len=null", "task.episode_len expects int, got null"),
])
def test_wrong_type_names_key_and_type(arg, msg):
    with pytest.raises(ConfigError) as e:
        load_config(["recipe=act_transfer_cube", arg])
    assert msg in str(e.value)


@pytest.mark.parametrize("arg, msg", [
    ("task=stacking", "task.name must be one of transfer_cube, insertion"),
    ("obs=rgb", "task.obs must be one of state, state_noqvel, pixels"),
    ("sampling.init=zeros", "sampling.init must be one of prefix, noise"),
    ("remac.prefix_input=dirty", "remac.prefix_input must be one of clean, noisy"),
    ("remac.self_cond_rows=some", "remac.self_cond_rows must be one of all, prefix"),
    ("remac.sigma_schedule=exp", "remac.sigma_schedule must be one of"),
    ("delay_model=gauss", "eval.delay_model must be one of"),
    ("methods=naive,tee", "did you mean te"),
    ("remac.q_min=9", "remac.q_min <= remac.q_max"),
    ("remac.q_max=20", "remac.q_max < policy.chunk_size"),
    ("cameras=nose", "task.cameras must be one of"),
])
def test_semantic_checks(arg, msg):
    with pytest.raises(ConfigError) as e:
        load_config(["recipe=act_transfer_cube", arg])
    assert msg in str(e.value)


# ----------------------------------------------------------------------------- (d, h) pairs

def test_check_async_pair():
    check_async_pair(4, 12, 20)
    check_async_pair(0, 20, 20)
    with pytest.raises(ConfigError, match=r"^h \+ d > P: h=12 \+ d=10 = 22 exceeds the chunk size P=20"):
        check_async_pair(10, 12, 20)
    with pytest.raises(ConfigError, match=r"^d >= P"):
        check_async_pair(20, 12, 20)
    with pytest.raises(ConfigError, match=r"^d > h"):
        check_async_pair(5, 4, 20)
    with pytest.raises(ConfigError, match=r"^h < 1"):
        check_async_pair(0, 0, 20)
    assert valid_horizons(2, 8) == [2, 3, 4, 5, 6]
    assert valid_horizons(0, 4) == [1, 2, 3, 4]
    assert valid_horizons(5, 8) == []


def test_invalid_eval_pairs_are_errors():
    with pytest.raises(ConfigError, match=r"h \+ d > P"):
        load_config(["recipe=act_transfer_cube", "delays=10"])  # h=12, P=20
    with pytest.raises(ConfigError, match=r"d >= P"):
        load_config(["recipe=act_transfer_cube", "delays=20"])
    with pytest.raises(ConfigError, match=r"d >= P"):
        load_config(["recipe=flow_transfer_cube", "horizons=all", "delays=16"])
    with pytest.raises(ConfigError, match=r"h \+ d > P.*no execution horizon"):
        load_config(["recipe=flow_transfer_cube", "horizons=all", "delays=9"])  # P=16: d <= h <= 7 impossible
    with pytest.raises(ConfigError, match=r"h \+ d > P") as e:
        load_config(["recipe=flow_transfer_cube", "horizons=8,14", "delays=0,4"])
    assert "(d=4, h=14)" in str(e.value) and "horizons=all" in str(e.value)  # names the way out
    # the same delays with every valid h, or a larger chunk, are fine
    load_config(["recipe=flow_transfer_cube", "horizons=all", "delays=0,4,8"])
    load_config(["recipe=act_transfer_cube", "delays=10", "policy.chunk_size=22", "remac.q_max=10"])


# ----------------------------------------------------------------------------- smoke

def test_smoke_shrinks_and_moves_outputs():
    cfg = load_config(["recipe=flow_transfer_cube", "smoke=true"])
    for key, value in SMOKE.items():
        assert OmegaConf.select(cfg, key) == value, key
    assert (cfg.data.episodes, cfg.pretrain.max_steps, cfg.pretrain.val_every) == (2, 30, 15)
    assert (cfg.pretrain.batch_size, cfg.remac.train.batch_size) == (16, 16)
    assert (cfg.remac.train.max_steps, cfg.remac.train.val_every) == (20, 10)
    assert (cfg.eval.episodes, cfg.eval.num_envs) == (2, 2) and cfg.eval.workers in (0, 1)
    assert cfg.data.dir == "data/transfer_cube_state_smoke"
    assert cfg.run_dir == "runs/flow_transfer_cube_smoke"
    assert cfg.task.episode_len == 400  # scripted demos need the full 400 steps


def test_explicit_overrides_beat_smoke():
    cfg = load_config(["pretrain.max_steps=77", "recipe=act_transfer_cube", "smoke=true",
                       "data.dir=data/mine", "run_dir=runs/mine", "eval.num_envs=3"], command="eval")
    assert cfg.pretrain.max_steps == 77 and cfg.eval.num_envs == 3
    assert cfg.data.dir == "data/mine" and cfg.run_dir == "runs/mine"
    assert cfg.pretrain.val_every == 15  # the rest is still shrunk


def test_smoke_from_the_recipe_file(tmp_path):
    p = tmp_path / "quick.yaml"
    p.write_text("smoke: true\ndata: {dir: data/q}\npretrain: {max_steps: 999}\n")
    cfg = load_config([f"recipe={p}"])
    assert cfg.pretrain.max_steps == 30 and cfg.data.dir == "data/q_smoke"
    assert cfg.run_dir == "runs/quick_smoke"
    assert load_config([f"recipe={p}", "smoke=false"]).pretrain.max_steps == 999


@pytest.mark.skipif(not _policies_available(), reason="remac_ft.policies not importable yet")
def test_smoke_shrinks_policy_dims():
    cfg = load_config(["recipe=act_transfer_cube", "smoke=true", "policy.decoder_layers=2"])
    assert cfg.policy.dim <= 32 and cfg.policy.encoder_layers == 1
    assert cfg.policy.decoder_layers == 2  # explicit wins
    assert cfg.policy.dim % cfg.policy.num_heads == 0


@pytest.mark.skipif(not _policies_available(), reason="remac_ft.policies not importable yet")
@pytest.mark.parametrize("recipe,switch", [("act_transfer_cube", "policy=flow"),
                                           ("flow_transfer_cube", "policy.type=act")])
def test_smoke_shrinks_the_policy_switched_to_on_the_command_line(recipe, switch):
    new = switch.split("=")[1]
    direct = load_config([f"recipe={new}_transfer_cube", "smoke=true"]).policy
    for args in ([f"recipe={recipe}", switch, "smoke=true"], [f"recipe={recipe}", "smoke=true", switch]):
        cfg = load_config(args).policy
        assert cfg.type == new
        layers = [k for k in direct if k.endswith("layers")]
        assert layers and all(cfg[k] == direct[k] == 1 for k in layers), (args, dict(cfg))
        assert cfg.dim == direct.dim == 32
    cfg = load_config([f"recipe={recipe}", switch, "smoke=true", "policy.dim=48", "policy.num_heads=3"]).policy
    assert cfg.dim == 48 and cfg.num_heads == 3  # explicit still wins


# ----------------------------------------------------------------------------- policy section

@pytest.mark.skipif(not _policies_available(), reason="remac_ft.policies not importable yet")
def test_policy_section_checked_by_its_config_class():
    with pytest.raises(ConfigError, match=r"policy\.dimm.*did you mean dim"):
        load_config(["recipe=act_transfer_cube", "policy.dimm=64"])
    with pytest.raises(ConfigError, match="unknown policy type 'nope'"):
        load_config(["policy=nope"])
    with pytest.raises(ConfigError, match="policy.dim expects int, got 'wide'"):
        load_config(["recipe=act_transfer_cube", "policy.dim=wide"])
    cfg = load_config(["recipe=act_transfer_cube", "policy.dim=64", "policy.image_channels=8,16"])
    assert cfg.policy.dim == 64 and list(cfg.policy.image_channels) == [8, 16]


@pytest.mark.skipif(not _policies_available(), reason="remac_ft.policies not importable yet")
def test_policy_section_typed_by_its_config_dataclass(tmp_path):
    p = tmp_path / "typed.yaml"
    p.write_text("policy: {type: act, dropout: 0, dim: '64', image_channels: [8, 16]}\n")
    pol = load_config([f"recipe={p}"]).policy
    assert type(pol.dropout) is float and pol.dim == 64 and list(pol.image_channels) == [8, 16]
    assert "vae_layers" not in pol  # the section keeps only the keys that were set
    for arg, msg in [("policy.chunk_size=null", "policy.chunk_size expects int, got null (ACTConfig)"),
                     ("policy.image_channels=8,x", "policy.image_channels expects a list of int, got [8, 'x']"),
                     ("policy.prefix_conditioning=maybe", "policy.prefix_conditioning expects bool")]:
        with pytest.raises(ConfigError) as e:
            load_config(["recipe=act_transfer_cube", arg])
        assert msg in str(e.value)


@pytest.mark.skipif(not _policies_available(), reason="remac_ft.policies not importable yet")
def test_policy_config_omegaconf_cannot_hold_is_left_to_from_dict():
    import dataclasses

    from remac_ft.policies import ChunkPolicy, PolicyConfig, register_policy
    from remac_ft.policies.registry import POLICY_REGISTRY

    @dataclasses.dataclass
    class OddConfig(PolicyConfig):
        tags: set = dataclasses.field(default_factory=set)  # no OmegaConf node for a set
        width: int = 8

    @register_policy
    class OddPolicy(ChunkPolicy):
        policy_type = "test_odd_config"
        config_class = OddConfig

    try:
        assert load_config(["policy=test_odd_config", "policy.width=16"]).policy.width == 16
        with pytest.raises(ConfigError, match=r"unknown key policy\.widht.*did you mean width"):
            load_config(["policy=test_odd_config", "policy.widht=16"])
    finally:
        POLICY_REGISTRY.pop(OddPolicy.policy_type)


def test_command_line_syntax_on_top_of_the_typed_nodes(tmp_path):
    cfg = load_config(["pretrain.ema=yes", "logger=none", "data.fps=none", "name='my run'",
                       "methods='naive', 'te'", "horizons=ALL", "kinetix.expert_seeds=3"])
    assert cfg.pretrain.ema is True and cfg.logger == "none" and cfg.data.fps is None
    assert cfg.name == "my run" and list(cfg.eval.methods) == ["naive", "te"] and cfg.eval.horizons == "all"
    assert list(cfg.kinetix.expert_seeds) == [3]
    assert list(load_config(["horizons=8"]).eval.horizons) == [8]
    p = tmp_path / "lone.yaml"
    p.write_text("task: {cameras: top, image_size: 96x128}\neval: {delays: 2, horizons: [4, '8']}\n")
    cfg = load_config([f"recipe={p}"])
    assert list(cfg.task.cameras) == ["top"] and list(cfg.task.image_size) == [96, 128]
    assert list(cfg.eval.delays) == [2] and list(cfg.eval.horizons) == [4, 8]
    with pytest.raises(ConfigError, match=r"pretrain\.max_steps expects int, got 5\.5 \(in .*lone\.yaml\)"):
        p.write_text("pretrain: {max_steps: 5.5}\n")
        load_config([f"recipe={p}"])


# ----------------------------------------------------------------------------- resolved config

def test_resolved_dict_round_trips(tmp_path):
    cfg = load_config(["recipe=act_transfer_cube", "pretrain.max_steps=123"])
    d = resolved_dict(cfg)
    assert type(d) is dict and type(d["eval"]["delays"]) is list
    path = save_resolved(cfg, tmp_path / "run" / "base")
    assert path.name == "recipe.yaml" and yaml.safe_load(path.read_text()) == d
    again = load_config([f"recipe={path}"])
    assert resolved_dict(again) == d
    # eval/merge with ckpt=RUN and no recipe start from the recipe the run saved
    ev = load_config([f"ckpt={tmp_path / 'run'}", "episodes=3"], command="eval")
    assert ev.pretrain.max_steps == 123 and ev.eval.episodes == 3 and ev.name == "act_transfer_cube"
