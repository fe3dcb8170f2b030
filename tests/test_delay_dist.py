"""remac.delay_dist: training delays drawn from a recorded trace instead of U{q..q_max}."""

import json

import pytest
import torch
from omegaconf import OmegaConf

from remac_ft.config.errors import ConfigError
from remac_ft.remac.delay_dist import sample_training_delays
from remac_ft.remac.schedules import sample_delays


def _trace(tmp_path, delays):
    rec = [{"tick": 0, "used": 0, "delay": 0}] + [{"tick": 0, "used": 0, "delay": d} for d in delays]
    path = tmp_path / "robot.json"
    path.write_text(json.dumps({"episodes": [{"seed": 1, "trace": rec, "estimator": {"prior": 2}}]}))
    return str(path)


def test_uniform_is_the_spec_draw():
    a = sample_training_delays("uniform", 64, 0.5, 0, 4, generator=torch.Generator().manual_seed(3))
    b = sample_delays(64, 0.5, 0, 4, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)


def test_trace_draw_follows_the_measured_delays_clipped_into_the_interval(tmp_path):
    path = _trace(tmp_path, [1] * 30 + [3] * 10 + [9] * 10)  # 9 > q_max = 4: counts as 4
    g = torch.Generator().manual_seed(0)
    d = sample_training_delays(path, 20000, 1.0, 0, 4, generator=g)
    freq = torch.bincount(d, minlength=5).float() / len(d)
    assert freq[0] == 0 and freq[2] == 0  # never measured
    assert abs(freq[1] - 0.6) < 0.02 and abs(freq[3] - 0.2) < 0.02 and abs(freq[4] - 0.2) < 0.02
    # annealing: at the start the interval is [q_max, q_max]; mid-way draws below q are raised to q
    assert set(sample_training_delays(path, 500, 0.0, 0, 4, generator=g).tolist()) == {4}
    mid = sample_training_delays(path, 500, 0.5, 0, 4, generator=g)
    assert mid.min() >= 2 and set(mid.tolist()) <= {2, 3, 4}
    # without annealing (training-time RTC): the whole [q_min, q_max] at once
    assert 1 in set(sample_training_delays(path, 500, 0.0, 0, 4, anneal=False, generator=g).tolist())


def test_config_refuses_a_missing_trace(tmp_path):
    from remac_ft.config.checks import validate
    from remac_ft.config.schema import RecipeConfig

    cfg = OmegaConf.structured(RecipeConfig)
    cfg.policy = {"type": "flow", "chunk_size": 8}
    cfg.remac.delay_dist = str(tmp_path / "nope.json")
    with pytest.raises(ConfigError, match="remac.delay_dist.*no such file"):
        validate(cfg)
    cfg.remac.delay_dist = _trace(tmp_path, [2, 3])
    validate(cfg)


@pytest.mark.parametrize("method", ["remac", "ttrtc", "official"])
def test_the_finetunes_train_on_the_traced_delays(tmp_path, method):
    from remac_ft.config.presets import preset_keys
    from remac_ft.config.schema import RemacConfig
    from remac_ft.policies import FlowConfig, FlowPolicy, ShapeMeta
    from remac_ft.remac.module import RemacModule

    torch.manual_seed(0)
    pol = FlowPolicy(FlowConfig(chunk_size=8, dim=16, num_heads=2, num_layers=1, num_steps=2), ShapeMeta(5, 3))
    cfg = OmegaConf.structured(RemacConfig(method="ttrtc" if method == "ttrtc" else "remac"))
    if method == "official":  # the released code's preset (remac.preset=official)
        for k, v in preset_keys("official", "flow").items():
            if k.startswith("remac."):
                OmegaConf.update(cfg, k[len("remac."):], v, merge=False)
    for k, v in {"q_max": 3, "anneal_delays": False, "curriculum": False,
                 "delay_dist": _trace(tmp_path, [2] * 20)}.items():
        OmegaConf.update(cfg, k, v, merge=False)
    m = RemacModule(pol, cfg, num_steps=2, dataset_size=16)
    g = torch.Generator().manual_seed(1)
    b = {"state": torch.randn(16, 5, generator=g), "actions": torch.randn(16, 8, 3, generator=g),
         "is_pad": torch.zeros(16, 8, dtype=torch.bool), "index": torch.arange(16)}
    _, logs = m.compute_losses(b)
    assert float(logs["d_mean"]) == 2.0  # every sample at the one measured delay (U{0..3} would vary)
