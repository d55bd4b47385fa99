"""The training engine: exact resume, non-finite steps, checkpoints that do not fit, a
short run whose loss falls."""

from __future__ import annotations

import json

import pytest
import torch
from trainkit import micro_cache, micro_preset, read_jsonl, state_close

from aydiv_cli.checkpoint import load_checkpoint
from aydiv_cli.console import Output
from aydiv_cli.errors import DataError, UsageError
from aydiv_cli.model import checkpoints as C
from aydiv_cli.model import detector as det_mod
from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader
from aydiv_cli.train.engine import TrainingDiverged, TrainOptions, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def micro(tmp_path_factory):
    return micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)


def _train(micro, out, *overrides, **opts):
    preset, cache = micro
    loaded = loader.load(str(preset), list(overrides))
    opts.setdefault("workers", 0)
    o = TrainOptions(out=out, cache_dir=cache, json_mode=True, **opts)
    return train(loaded, o, Output(json_mode=True))


def _steps(run) -> dict[int, dict]:
    return {r["global_step"]: r["loss"] for r in read_jsonl(run / "metrics.jsonl")
            if r["kind"] == "step"}  # fmt: skip


def test_resume_equals_uninterrupted_run(micro, tmp_path):
    # 8 frames, batch 2: 4 steps an epoch; stop inside epoch 1, resume across the epoch end
    # (with its validation) with DataLoader workers this time: same losses, same weights.
    a = _train(micro, tmp_path / "a", max_steps=6)
    assert (a.stopped, a.epoch, a.step, a.global_step) == ("max_steps", 1, 2, 6)
    b1 = _train(micro, tmp_path / "b", max_steps=3)
    assert (b1.stopped, b1.global_step) == ("max_steps", 3)
    b2 = _train(micro, tmp_path / "b", max_steps=6, resume=True, workers=1)
    assert (b2.epoch, b2.step, b2.global_step) == (1, 2, 6)

    la, lb = _steps(tmp_path / "a"), _steps(tmp_path / "b")
    assert sorted(la) == sorted(lb) == [1, 2, 3, 4, 5, 6]
    for g in la:
        for k, v in la[g].items():
            assert lb[g][k] == pytest.approx(v, rel=1e-5, abs=1e-6), (g, k)
    ca = load_checkpoint(tmp_path / "a/checkpoints/last.pt")
    cb = load_checkpoint(tmp_path / "b/checkpoints/last.pt")
    assert state_close(ca["model"], cb["model"]) == []
    assert ca["scheduler"]["last_epoch"] == cb["scheduler"]["last_epoch"] == 6
    sa, sb = ca["optimizer"]["state"], cb["optimizer"]["state"]
    assert all(torch.allclose(sa[i]["exp_avg"], sb[i]["exp_avg"], atol=1e-7) for i in sa)
    # the epoch-1 validation ran in both, and the log reads as one run
    for run in ("a", "b"):
        kinds = [r["kind"] for r in read_jsonl(tmp_path / run / "metrics.jsonl")]
        assert kinds.count("val") == 1 and kinds.count("epoch") == 1
    assert (tmp_path / "b/checkpoints/epoch-0001.pt").is_file()
    assert (tmp_path / "b/checkpoints/best.pt").is_file()


def test_fresh_run_refuses_existing_and_resume_checks_preset(micro, tmp_path):
    _train(micro, tmp_path / "r", max_steps=1)
    with pytest.raises(UsageError, match="already holds a run"):
        _train(micro, tmp_path / "r", max_steps=1)
    with pytest.raises(UsageError, match="differs in train.optimizer.lr"):
        _train(micro, tmp_path / "r", "train.optimizer.lr=0.5", max_steps=2, resume=True)
    with pytest.raises(DataError, match="nothing to resume"):
        _train(micro, tmp_path / "none", resume=True)
    # checkpoints are plain data: weights_only loads them
    state = torch.load(tmp_path / "r/checkpoints/last.pt", weights_only=True)
    assert state["format"] == C.FORMAT and state["global_step"] == 1


def _poison(calls):
    """A Detector.forward whose training loss is NaN on the chosen calls (1-based)."""
    orig, seen = det_mod.Detector.forward, [0]

    def forward(model, batch):
        out = orig(model, batch)
        if model.training:
            seen[0] += 1
            if seen[0] in calls or "all" in calls:
                out = {**out, "rpn_box": out["rpn_box"] * float("nan")}
                out["total"] = out["total"] * float("nan")
        return out

    return forward


def test_nonfinite_loss_skips_the_step(micro, tmp_path, monkeypatch):
    monkeypatch.setattr(det_mod.Detector, "forward", _poison({2}))
    s = _train(micro, tmp_path / "n", "train.val.every=0", max_steps=3)
    assert s.global_step == 3 and s.skipped_steps == 1
    log = read_jsonl(tmp_path / "n/metrics.jsonl")
    skip = [r for r in log if r.get("event") == "skip"]
    assert len(skip) == 1 and skip[0]["global_step"] == 2 and "rpn_box=nan" in skip[0]["terms"]
    assert len(skip[0]["frames"]) == 2
    ck = load_checkpoint(tmp_path / "n/checkpoints/last.pt")
    adam_steps = {int(v["step"]) for v in ck["optimizer"]["state"].values()}
    assert adam_steps == {2}  # 3 steps, one skipped
    assert ck["scheduler"]["last_epoch"] == 3  # the schedule still advanced


def test_nonfinite_losses_in_a_row_abort(micro, tmp_path, monkeypatch):
    monkeypatch.setattr(det_mod.Detector, "forward", _poison({"all"}))
    with pytest.raises(TrainingDiverged, match=r"3 non-finite losses in a row") as e:
        _train(micro, tmp_path / "d", "train.val.every=0", "train.max_nonfinite=3")
    assert "train.max_nonfinite" in str(e.value) and "on frames synth-train-" in str(e.value)
    assert e.value.exit_code == 1


def test_checkpoint_of_another_model_names_the_module(micro, tmp_path):
    preset, _ = micro
    lidar = loader.load(str(preset))
    other = loader.load(
        str(preset),
        ["model.image_backbone.name=conv", "model.roi_fusion.name=concat",
         "model.backbone3d.channels=[8,16,32,24]"],
    )  # fmt: skip
    torch.manual_seed(0)
    ckpt = {"format": C.FORMAT, "model": build_detector(lidar).state_dict(),
            "preset": "synth-micro", "stages": C.stages_of(lidar.preset.model)}  # fmt: skip
    model = build_detector(other)
    with pytest.raises(DataError) as e:
        C.load_model_state(model, ckpt, "x.pt", other.preset, other.preset.model)
    msg = str(e.value)
    assert "\n" not in msg
    assert "module image_backbone: in this model but not in the checkpoint" in msg
    assert "module backbone3d" in msg and "differ in shape" in msg
    assert "trained with preset synth-micro (image_backbone none" in msg


def test_short_training_loss_falls(micro, tmp_path):
    # 4 epochs over 8 frames without augmentation: the epoch mean loss must fall clearly
    s = _train(
        micro, tmp_path / "f", "train.epochs=4", "train.val.every=0", "augment.enabled=false",
        "train.optimizer.lr=0.003",
    )  # fmt: skip
    assert s.stopped == "completed" and s.global_step == 16
    epochs = [r for r in read_jsonl(tmp_path / "f/metrics.jsonl") if r["kind"] == "epoch"]
    total = [e["loss"]["total"] for e in epochs]
    assert len(total) == 4
    assert total[-1] < 0.8 * total[0], total
    assert sorted(p.name for p in (tmp_path / "f/checkpoints").iterdir()) == [
        "epoch-0002.pt", "epoch-0003.pt", "epoch-0004.pt", "last.pt",
    ]  # keep: 3  # fmt: skip
    json.dumps(s.as_dict())


def test_tensorboard_event_files_when_installed(micro, tmp_path):
    pytest.importorskip("tensorboard")
    _train(micro, tmp_path / "tb", "train.val.every=0", max_steps=1)
    assert list((tmp_path / "tb/tensorboard").glob("events.out.tfevents.*"))


@pytest.mark.parametrize("name", ["onecycle", "cosine", "constant"])
def test_schedules_follow_the_preset(name, tmp_path):
    from aydiv_cli.train.config import TrainConfig
    from aydiv_cli.train.optim import build_optimizer, build_scheduler

    cfg = TrainConfig.model_validate({"optimizer": {"lr": 0.01}, "schedule": {"name": name}})
    p = torch.nn.Parameter(torch.zeros(3))
    opt = build_optimizer([p], cfg)
    sched = build_scheduler(opt, cfg, 100)
    lrs = []
    for _ in range(100):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert isinstance(opt, torch.optim.AdamW)
    if name == "constant":
        assert lrs == [0.01] * 100
        return
    assert lrs[0] == pytest.approx(0.001, rel=1e-3)  # lr / div_factor
    assert max(lrs) == pytest.approx(0.01, rel=1e-3) and 38 <= lrs.index(max(lrs)) <= 41
    assert lrs[-1] < 1e-4
    torch.save(sched.state_dict(), tmp_path / "s.pt")  # plain data: loads with weights_only
    sched.load_state_dict(torch.load(tmp_path / "s.pt", weights_only=True))


@pytest.mark.parametrize("name", ["onecycle", "cosine", "constant"])
def test_lr_scale_scales_a_module_over_its_whole_schedule(name):
    from aydiv_cli.train.config import TrainConfig
    from aydiv_cli.train.optim import base_lr, build_optimizer, build_scheduler, param_groups

    cfg = TrainConfig.model_validate(
        {"optimizer": {"lr": 0.01, "lr_scale": {"image": 0.1, "image.head": 0.5}},
         "schedule": {"name": name}}
    )  # fmt: skip
    named = [(n, torch.nn.Parameter(torch.zeros(2)))
             for n in ("image.w", "image.head.w", "images.w", "bev.w")]  # fmt: skip
    opt = build_optimizer(param_groups(named, cfg), cfg)
    sched = build_scheduler(opt, cfg, 50)
    # the longest whole-name prefix wins; "images" is not under "image"
    members = {g["lr_scale"]: [id(q) for q in g["params"]] for g in opt.param_groups}
    assert members == {0.1: [id(named[0][1])], 0.5: [id(named[1][1])],
                       1.0: [id(named[2][1]), id(named[3][1])]}  # fmt: skip
    for _ in range(50):
        lrs = {g["lr_scale"]: g["lr"] for g in opt.param_groups}
        assert lrs[0.1] == pytest.approx(0.1 * lrs[1.0], rel=1e-9)
        assert lrs[0.5] == pytest.approx(0.5 * lrs[1.0], rel=1e-9)
        assert base_lr(opt) == pytest.approx(lrs[1.0], rel=1e-9)  # what the logs show
        opt.step()
        sched.step()


def test_lr_scale_naming_no_parameter_is_refused(micro, tmp_path):
    with pytest.raises(UsageError, match=r"lr_scale: imgae_backbone names no trainable"):
        _train(micro, tmp_path / "r", "train.optimizer.lr_scale.imgae_backbone=0.1")
    assert not (tmp_path / "r" / "checkpoints").exists()


def test_ctrl_c_during_validation_leaves_it_pending(micro, tmp_path, monkeypatch):
    import os
    import signal

    from aydiv_cli.train import validation

    orig = validation.predict_cache

    def interrupted(*a, **k):
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C while validating
        return orig(*a, **k)

    monkeypatch.setattr(validation, "predict_cache", interrupted)
    s = _train(micro, tmp_path / "v", "train.epochs=1")
    assert (s.stopped, s.epoch, s.global_step) == ("interrupted", 1, 4)
    ck = load_checkpoint(tmp_path / "v/checkpoints/last.pt")
    assert ck["val_pending"] and ck["epoch"] == 1 and ck["best"] is None
    monkeypatch.setattr(validation, "predict_cache", orig)
    s = _train(micro, tmp_path / "v", "train.epochs=1", resume=True)
    assert s.stopped == "completed" and s.best is not None and s.best["epoch"] == 1
    kinds = [r["kind"] for r in read_jsonl(tmp_path / "v/metrics.jsonl")]
    assert kinds.count("val") == 1 and (tmp_path / "v/checkpoints/best.pt").is_file()
