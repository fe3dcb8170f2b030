"""A run interrupted mid-epoch and resumed with resume=true ends bit-identical to a run that
was never interrupted (pretraining and REMAC), and checkpoints are named step=N.ckpt."""

from __future__ import annotations

import shutil
import warnings

import lightning as L
import pytest
import torch
from safetensors.torch import load_file

from remac_ft.config.loader import load_config
from remac_ft.remac import fit as fit_mod
from remac_ft.training import pretrain as pretrain_mod

# 400 samples in the training episode, batch 64: 6 batches an epoch. 10 steps with a
# checkpoint every 4 steps and a crash after step 4: the resume starts mid-epoch (4 % 6)
# and crosses an epoch boundary (step 6).
STEPS, EVERY, CRASH = 10, 4, 4


@pytest.fixture(scope="module")
def demos(tc_demos):
    return tc_demos


def cfg_for(demos, run_dir, *extra):
    return load_config(["recipe=flow_transfer_cube", "smoke=true", f"data.dir={demos}", f"run_dir={run_dir}",
                        "logger=none", f"pretrain.max_steps={STEPS}", f"pretrain.val_every={EVERY}",
                        "pretrain.batch_size=64", f"remac.train.max_steps={STEPS}", f"remac.train.val_every={EVERY}",
                        "remac.train.batch_size=64", *extra], command="fit")


class Crash(Exception):
    pass


class CrashAfter(L.Callback):
    def __init__(self, step: int):
        self.step = step

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        if trainer.global_step == self.step:
            raise Crash(f"simulated crash after step {self.step}")


class StartStep(L.Callback):
    """Records the global step a run's training starts from (0 unless it resumed)."""

    def __init__(self):
        self.steps = []

    def on_train_start(self, trainer, module):
        self.steps.append(trainer.global_step)


def _with_callback(monkeypatch, module, callback):
    real = module.make_trainer

    def make_trainer(*a, callbacks=(), **kw):
        return real(*a, callbacks=[*callbacks, callback], **kw)

    monkeypatch.setattr(module, "make_trainer", make_trainer)


def _interrupted_then_resumed(monkeypatch, module, run_fn, demos, run_dir):
    with monkeypatch.context() as m:
        _with_callback(m, module, CrashAfter(CRASH))
        with pytest.raises(Crash):
            run_fn(cfg_for(demos, run_dir))
    start = StartStep()
    with warnings.catch_warnings(record=True) as caught, monkeypatch.context() as m:
        warnings.simplefilter("always")
        _with_callback(m, module, start)
        run_fn(cfg_for(demos, run_dir, "resume=true"))
    assert not [w for w in caught if "not resumable" in str(w.message)]
    # fixed seeds make a restart from step 0 end with the same weights: the step the
    # resumed run started from is what shows it resumed (last.ckpt is step CRASH's)
    assert start.steps == [CRASH]


@pytest.fixture(scope="module")
def straight(demos, tmp_path_factory):
    run = tmp_path_factory.mktemp("straight")
    cfg = cfg_for(demos, run)
    pretrain_mod.run_pretrain(cfg)
    fit_mod.run_finetune(cfg)
    return run


def test_pretrain_resume_mid_epoch_is_exact(straight, demos, tmp_path, monkeypatch):
    ckpts = sorted(p.name for p in (straight / "lightning_pretrain").glob("*.ckpt"))
    assert ckpts == ["last.ckpt", f"step={2 * EVERY}.ckpt"]  # one "step" prefix, not "stepstep"
    _interrupted_then_resumed(monkeypatch, pretrain_mod, pretrain_mod.run_pretrain, demos, tmp_path)
    a = load_file(str(straight / "base" / "model.safetensors"))
    b = load_file(str(tmp_path / "base" / "model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_remac_resume_mid_epoch_is_exact(straight, demos, tmp_path, monkeypatch):
    shutil.copytree(straight / "base", tmp_path / "base")
    _interrupted_then_resumed(monkeypatch, fit_mod, fit_mod.run_finetune, demos, tmp_path)
    name = "remac/adapter/adapter_model.safetensors"
    a, b = load_file(str(straight / name)), load_file(str(tmp_path / name))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    ckpt = torch.load(tmp_path / "lightning_remac" / "last.ckpt", weights_only=True, map_location="cpu")
    assert ckpt["remac_self_cond_cache"]["cached"].any()  # the A~ drawn before the crash were kept


def test_remac_resume_reads_last_ckpt(straight, demos, tmp_path, monkeypatch):
    """The resumed REMAC run continues from what last.ckpt holds: a LoRA weight and the A~
    cache tampered in it change the finished adapter (a run that ignored the checkpoint, or
    redrew A~, would end equal to the straight run)."""
    shutil.copytree(straight / "base", tmp_path / "base")
    with monkeypatch.context() as m:
        _with_callback(m, fit_mod, CrashAfter(CRASH))
        with pytest.raises(Crash):
            fit_mod.run_finetune(cfg_for(demos, tmp_path))
    path = tmp_path / "lightning_remac" / "last.ckpt"
    ckpt = torch.load(path, weights_only=True, map_location="cpu")
    assert ckpt["global_step"] == CRASH and ckpt["remac_self_cond_cache"]["cached"].any()
    key = next(k for k in ckpt["state_dict"] if "lora_B" in k)
    ckpt["state_dict"][key] = ckpt["state_dict"][key] + 0.05
    ckpt["remac_self_cond_cache"]["cache"] += 1.0
    torch.save(ckpt, path)
    fit_mod.run_finetune(cfg_for(demos, tmp_path, "resume=true"))
    name = "remac/adapter/adapter_model.safetensors"
    a, b = load_file(str(straight / name)), load_file(str(tmp_path / name))
    assert any(not torch.equal(a[k], b[k]) for k in a)


def test_resumable_loader_keeps_the_shuffled_order_of_a_plain_loader():
    """Uninterrupted runs draw exactly what they drew before (published results stand)."""
    from torch.utils.data import DataLoader

    from remac_ft.training.resume import ResumableLoader

    data = list(range(50))
    plain = DataLoader(data, batch_size=8, shuffle=True, drop_last=True, generator=torch.Generator().manual_seed(3))
    ours = ResumableLoader(data, 8, drop_last=True, seed=3)
    for _ in range(3):  # epochs: the generator carries over between them in both
        assert [b.tolist() for b in plain] == [b.tolist() for b in ours]
    it = iter(ours)
    first = [next(it).tolist() for _ in range(2)]
    state = ours.state_dict()
    rest = [b.tolist() for b in it]
    again = ResumableLoader(data, 8, drop_last=True, seed=0)
    again.load_state_dict(state)
    assert [b.tolist() for b in again] == rest and len(first + rest) == len(ours)
