"""Trainer: learning on real data in a small version, exact resume, DDP equals single process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from stlie.training.config import DataConfig, ModelConfig, TrainConfig, load_train_config
from stlie.training.sequences import MotionSet, mirror_keypoints
from stlie.features import ARM_LIE, keypoints_to_arm_lie
from stlie.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]


def _synthetic_motion(seed: int = 0) -> MotionSet:
    """Smooth arm motion (sinusoids of the elbows and wrists) in the arm_lie format."""
    from stlie.skeleton import ARM

    rng = np.random.default_rng(seed)
    seqs = []
    for _ in range(6):
        t = np.arange(200) / 25.0
        rest = ARM.rest_positions()[1:]
        kp = np.repeat(rest[None], len(t), 0)
        for j, amp in ((1, 0.15), (2, 0.25), (4, 0.15), (5, 0.25)):
            f, ph = rng.uniform(0.3, 1.0), rng.uniform(0, 6)
            kp[:, j, 0] += amp * np.sin(2 * np.pi * f * t + ph)
            kp[:, j, 1] += 0.5 * amp * np.cos(2 * np.pi * f * t + ph)
        seqs.append(keypoints_to_arm_lie(kp)[0])
    return MotionSet(ARM_LIE, seqs[:5], seqs[5:], {"kind": "synthetic"})


def _tiny(out: Path, **kw) -> TrainConfig:
    base = dict(name="tiny", data=DataConfig(kind="arm"), model=ModelConfig(hidden_per_bone=4, recurrent_steps=2, window=8, dropout=0.1),
                steps=12, batch_size=8, horizon=4, val_every=6, checkpoint_every=3, val_windows=16, out_dir=str(out))
    base.update(kw)
    return TrainConfig(**base)


def test_training_reduces_validation_loss(tmp_path):
    cfg = _tiny(tmp_path, steps=80, val_every=40, lr=3e-3)
    tr = Trainer(cfg, tmp_path, motion=_synthetic_motion(), progress=False)
    before = tr.validate()
    tr.fit()
    assert tr.best_val < 0.8 * before
    assert (tmp_path / "best.pt").is_file() and (tmp_path / "last.pt").is_file()


def test_resume_continues_exactly(tmp_path):
    motion = _synthetic_motion()
    straight = Trainer(_tiny(tmp_path / "a"), tmp_path, motion=motion, progress=False)
    straight.fit()
    first = Trainer(_tiny(tmp_path / "b"), tmp_path, motion=motion, progress=False)
    first.fit(max_steps=6)  # "killed" after 6 steps; last.pt written at step 6
    resumed = Trainer(_tiny(tmp_path / "b"), tmp_path, motion=motion, progress=False)
    assert resumed.step == 6
    resumed.fit()
    for (n, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-6), n


def test_weight_averaging_exports_the_average_and_resumes_exactly(tmp_path):
    motion = _synthetic_motion()
    decay = 0.9
    tr = Trainer(_tiny(tmp_path / "a", ema_decay=decay), tmp_path, motion=motion, progress=False)
    avg: dict = {}
    for _ in range(5):  # the average, by its definition (it starts at the first step's weights), next to the trainer's
        tr.train_step()
        for n, p in tr.model.named_parameters():
            avg[n] = decay * avg[n] + (1 - decay) * p.detach() if n in avg else p.detach().clone()
    exported = dict(tr.exported.named_parameters())
    raw = dict(tr.model.named_parameters())
    for n in avg:
        assert torch.allclose(exported[n], avg[n], atol=1e-6), n
    assert any(not torch.allclose(exported[n], raw[n]) for n in avg)  # it is not the trained weights
    tr._save(best=True)
    from stlie.checkpoint import load_checkpoint

    best = load_checkpoint(tmp_path / "a" / "best.pt")["model_state"]
    assert all(torch.equal(best[n], avg_n) for n, avg_n in tr.exported.state_dict().items())
    # killed and resumed: the raw weights and the average both carry on exactly
    straight = Trainer(_tiny(tmp_path / "b", ema_decay=decay), tmp_path, motion=motion, progress=False)
    straight.fit()
    first = Trainer(_tiny(tmp_path / "c", ema_decay=decay), tmp_path, motion=motion, progress=False)
    first.fit(max_steps=6)
    resumed = Trainer(_tiny(tmp_path / "c", ema_decay=decay), tmp_path, motion=motion, progress=False)
    assert resumed.step == 6
    resumed.fit()
    for model in ("model", "exported"):
        for (n, a), b in zip(getattr(straight, model).state_dict().items(), getattr(resumed, model).state_dict().values()):
            assert torch.allclose(a, b, atol=1e-6), (model, n)


def test_resume_refuses_a_different_config(tmp_path):
    from stlie.errors import ConfigError

    motion = _synthetic_motion()
    Trainer(_tiny(tmp_path), tmp_path, motion=motion, progress=False).fit(max_steps=3)
    with pytest.raises(ConfigError, match=r"different config \(differs in: lr\)"):
        Trainer(_tiny(tmp_path, lr=0.5), tmp_path, motion=motion, progress=False)


def test_resume_accepts_a_different_thread_count(tmp_path):
    motion, threads = _synthetic_motion(), torch.get_num_threads()
    try:
        Trainer(_tiny(tmp_path, threads=1), tmp_path, motion=motion, progress=False).fit(max_steps=3)
        resumed = Trainer(_tiny(tmp_path, threads=2, checkpoint_every=5), tmp_path, motion=motion, progress=False)
    finally:
        torch.set_num_threads(threads)
    assert resumed.step == 3


def test_mirror_swaps_sides_and_reflects():
    from stlie.skeleton import ARM

    kp = ARM.rest_positions()[1:] + 0.01
    m = mirror_keypoints(kp)
    assert np.allclose(m[0, 1], -kp[3, 1]) and np.allclose(mirror_keypoints(m), kp)


def test_shipped_configs_load():
    for path in sorted((ROOT / "configs/models").glob("*.yaml")):
        load_train_config(str(path))


def test_shipped_training_configs_are_found_from_any_directory(tmp_path, monkeypatch):
    from stlie.errors import ConfigError

    monkeypatch.chdir(tmp_path)  # no configs/ here, as for a user of the installed package
    want = load_train_config(str(ROOT / "configs/models/arm_dctmlp.yaml"))
    for name in ("configs/models/arm_dctmlp.yaml", "models/arm_dctmlp.yaml", "arm_dctmlp.yaml", "arm_dctmlp"):
        assert load_train_config(name) == want, name
    (tmp_path / "arm_dctmlp.yaml").write_text("name: mine\nsteps: 7\n")  # a file of the user's own wins over the shipped one
    assert load_train_config("arm_dctmlp.yaml").steps == 7
    with pytest.raises(ConfigError, match=r"no training config 'arm_dctmpl'.*shipped: .*arm_dctmlp"):
        load_train_config("arm_dctmpl")
    with pytest.raises(ConfigError, match="does not exist"):
        load_train_config("configs/models/nope.yaml")


@pytest.mark.data
@pytest.mark.slow
def test_ddp_two_processes_match_single_process(tmp_path, data_root):
    cfg = _tiny(tmp_path, steps=3, val_every=3, checkpoint_every=3, batch_size=8,
                model=ModelConfig(hidden_per_bone=4, recurrent_steps=2, window=8, dropout=0.0),
                data=DataConfig(kind="arm", cmu_actions=["basketball_signal"], assembly=False, mirror=False))
    path = tmp_path / "tiny.yaml"
    d = cfg.to_dict()
    path.write_text(yaml.safe_dump(d))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "STLIE_DATA": str(data_root)}
    single, ddp = tmp_path / "single", tmp_path / "ddp"
    subprocess.run([sys.executable, "-m", "stlie.cli", "train", str(path), "--out-dir", str(single), "--no-progress"], check=True, env=env, timeout=240)
    subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29517",
                    "-m", "stlie.cli", "train", str(path), "--out-dir", str(ddp), "--no-progress"], check=True, env=env, timeout=240)
    sa, sb = (torch.load(d / "last.pt", weights_only=False) for d in (single, ddp))
    assert sa["step"] == sb["step"] == 3
    a, b = sa["model_state"], sb["model_state"]
    for n in a:
        assert torch.allclose(a[n], b[n], atol=1e-5), n
    # And training moved the weights (the comparison is not between two untouched inits).
    torch.manual_seed(cfg.seed)
    from stlie.models.sthrn import STHRN, STHRNConfig

    init = STHRN(STHRNConfig.from_dict(sa["model_config"])).state_dict()
    assert any(not torch.allclose(init[n], a[n]) for n in a)


def test_warm_start_continues_from_another_runs_weights(tmp_path):
    from stlie.errors import ConfigError

    motion = _synthetic_motion()
    src = Trainer(_tiny(tmp_path / "src"), tmp_path, motion=motion, progress=False)
    src.fit()
    tail = Trainer(_tiny(tmp_path / "tail", init_from=str(tmp_path / "src" / "last.pt"), steps=4, lr_decay=0.01), tmp_path,
                   motion=motion, progress=False)
    assert tail.step == 0 and tail.init_step == src.step
    for (n, a), b in zip(src.model.state_dict().items(), tail.model.state_dict().values()):
        assert torch.equal(a, b), n
    assert tail.validate() == pytest.approx(src.validate(), rel=1e-6)  # the same model, not a fresh one
    tail.fit()
    assert torch.load(tmp_path / "tail" / "best.pt", weights_only=False)["init_step"] == src.step
    # on resume the tail's own last.pt wins; a different architecture is refused
    assert Trainer(_tiny(tmp_path / "tail", init_from=str(tmp_path / "src" / "last.pt"), steps=4, lr_decay=0.01), tmp_path,
                   motion=motion, progress=False).step == 4
    other = dict(hidden_per_bone=5, recurrent_steps=2, window=8, dropout=0.1)
    with pytest.raises(ConfigError, match="model config differs"):
        Trainer(_tiny(tmp_path / "bad", init_from=str(tmp_path / "src" / "last.pt"), model=ModelConfig(**other)), tmp_path,
                motion=motion, progress=False)


def test_validation_can_roll_out_past_the_training_horizon(tmp_path):
    motion = _synthetic_motion()
    short = Trainer(_tiny(tmp_path / "a"), tmp_path, motion=motion, progress=False)
    long = Trainer(_tiny(tmp_path / "b", val_horizon=12), tmp_path, motion=motion, progress=False)
    assert short.val_batch.shape[1] == 8 + 1 + 4 and long.val_batch.shape[1] == 8 + 1 + 12
    assert long.train_sampler.length == 8 + 1 + 4  # training still rolls out 4 frames
    # the same weights judged over 12 frames: errors grow with the horizon
    long.model.load_state_dict(short.model.state_dict())
    assert np.isfinite(long.validate()) and long.validate() != short.validate()


def test_evaluation_report_names_the_run_and_step(tmp_path):
    from stlie.commands.evaluate import _provenance

    motion = _synthetic_motion()
    Trainer(_tiny(tmp_path / "src"), tmp_path, motion=motion, progress=False).fit()
    Trainer(_tiny(tmp_path / "tail", init_from=str(tmp_path / "src" / "last.pt"), steps=6, val_horizon=7), tmp_path,
            motion=motion, progress=False).fit()
    line, info = _provenance(str(tmp_path / "tail" / "best.pt"))
    assert info["run"] == "tiny" and info["init_step"] == 12 and info["val_horizon"] == 7
    assert f"step {info['step']:,} after a warm start from step 12" in line and "over 7 frames" in line


LITERAL_MODEL = dict(embedding="bone", temporal_state_reads="current", init="gaussian", residual="none")
LITERAL_LOSS = dict(loss_weights="paper", loss_error="norm")


def test_the_papers_literal_options_reach_the_model_and_the_loss(tmp_path):
    from stlie.models.loss import bone_weights
    from stlie.skeleton import ARM

    motion = _synthetic_motion()
    model = ModelConfig(hidden_per_bone=4, recurrent_steps=2, window=8, dropout=0.1, init_std=0.5, **LITERAL_MODEL)
    tr = Trainer(_tiny(tmp_path / "lit", model=model, **LITERAL_LOSS), tmp_path, motion=motion, progress=False)
    cfg = tr.model.cfg
    assert {k: getattr(cfg, k) for k in LITERAL_MODEL} == LITERAL_MODEL and cfg.init_std == 0.5
    # eq. 15's weights, one per bone triplet (constant dims are masked: here the still clavicles)
    per_bone, want = tr.weights.view(-1, 3).amax(1).numpy(), bone_weights(ARM, "paper")
    live = per_bone > 0
    assert live.sum() == 4
    np.testing.assert_allclose(per_bone[live] / per_bone.max(), want[live] / want[live].max(), rtol=1e-6)
    assert tr.groups is not None and tr.groups.tolist() == [d // 3 for d in range(18)]
    ours = Trainer(_tiny(tmp_path / "ours"), tmp_path, motion=motion, progress=False)
    assert ours.groups is None and not torch.allclose(ours.weights, tr.weights)
    assert np.isfinite(tr.train_step()) and np.isfinite(tr.validate())


def test_runs_saved_before_the_literal_options_still_resume_and_warm_start(tmp_path):
    from stlie.checkpoint import save_checkpoint

    motion = _synthetic_motion()
    Trainer(_tiny(tmp_path / "old"), tmp_path, motion=motion, progress=False).fit(max_steps=3)
    last = tmp_path / "old" / "last.pt"
    state = torch.load(last, weights_only=False)
    for key in (*LITERAL_MODEL, "init_std"):  # what a run from before these options holds
        del state["config"]["model"][key], state["model_config"][key]
    for key in LITERAL_LOSS:
        del state["config"][key]
    save_checkpoint(last, state)
    assert Trainer(_tiny(tmp_path / "old"), tmp_path, motion=motion, progress=False).step == 3
    assert Trainer(_tiny(tmp_path / "tail", init_from=str(last)), tmp_path, motion=motion, progress=False).init_step == 3


def test_h36m_paper_config_is_the_literal_paper():
    cfg = load_train_config(str(ROOT / "configs/models/h36m_paper.yaml"))
    assert {k: getattr(cfg.model, k) for k in LITERAL_MODEL} == LITERAL_MODEL
    assert {k: getattr(cfg, k) for k in LITERAL_LOSS} == LITERAL_LOSS and cfg.loss == "bone_weighted"
    assert cfg.batch_size == 32 and cfg.model.per_frame_weights and cfg.model.window == 49
    # the one option kept at our form (it does not train literally: see the config's header)
    assert cfg.model.normalise_gates
    for other in ("h36m_paper_tail", "h36m_paper_cosine", "arm_sthrn"):  # ours
        m = load_train_config(str(ROOT / f"configs/models/{other}.yaml")).model
        assert (m.embedding, m.temporal_state_reads, m.init) == ("frame", "previous", "uniform")


@pytest.mark.parametrize("bad", [{"grad_clip": -5}, {"val_every": 0}, {"input_dropout": 7.0}, {"max_horizon": 4, "horizon": 10},
                                 {"threads": -2}, {"ema_decay": 1.5}, {"consistency_weight": -1.0}, {"model": {"window": 0}},
                                 {"model": {"dropout": 3.0}}])
def test_out_of_range_training_settings_are_named_before_training(tmp_path, bad):
    import yaml

    from stlie.errors import ConfigError
    from stlie.training.config import load_train_config

    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump({"name": "x", **bad}))
    with pytest.raises(ConfigError, match="out of range: " + next(iter(bad if "model" not in bad else {f"model.{k}": 0 for k in bad["model"]}))):
        load_train_config(str(path))


def _steady_config(out: Path, weight: float, **kw) -> TrainConfig:
    return _tiny(out, model=ModelConfig(kind="dctmlp", window=8, width=16, blocks=2, dropout=0.0), horizon=6,
                 consistency_weight=weight, horizon_weighting="inverse_zero_velocity", **kw)


def test_steadiness_is_zero_for_a_forecast_that_agrees_with_itself_and_positive_for_one_that_jumps(tmp_path):
    """The steadiness term compares the forecast from a window shifted by a fraction of a frame with the unshifted
    forecast at the same instants. On motion linear in time, extrapolating the last velocity forecasts the same
    instants from either window (0); holding the last frame lands each instant where the shifted window ends instead."""
    tr = Trainer(_steady_config(tmp_path, 1.0), tmp_path, motion=_synthetic_motion(), progress=False)
    n, h = tr.cfg.model.window + 1, 6
    x0, v = torch.randn(4, 1, 18) * 0.3, torch.randn(4, 1, 18) * 0.05
    obs = x0 + v * torch.arange(n + 1, dtype=torch.float32)[None, :, None]  # the window and its next frame
    w = torch.ones(h)
    velocity = lambda o, k: o[:, -1:] + (o[:, -1:] - o[:, -2:-1]) * torch.arange(1, k + 1, dtype=torch.float32)[None, :, None]  # noqa: E731
    hold = lambda o, k: o[:, -1:].expand(-1, k, -1)  # noqa: E731
    shift = torch.full((4, 1, 1), 0.5)
    assert float(tr._steadiness(velocity, obs, velocity(obs[:, :n], h), w, shift)) < 1e-6
    jumps = float(tr._steadiness(hold, obs, hold(obs[:, :n], h), w, shift))
    half_frame = float(tr._arm(0.5 * (obs[:, n - 1 : n] + obs[:, n:]), obs[:, n - 1 : n]).mean())
    assert jumps == pytest.approx(half_frame, rel=1e-5) and jumps > 1e-3


def test_training_for_steadiness_makes_forecasts_steadier(tmp_path):
    """The same tiny DCT-MLP, the same batches, with and without the steadiness term: with it, forecasts from
    windows half a frame apart disagree less on validation. The history records it either way."""
    motion = _synthetic_motion()
    got = {}
    for weight in (0.0, 300.0):
        tr = Trainer(_steady_config(tmp_path / str(weight), weight, steps=60, val_every=60, lr=3e-3), tmp_path,
                     motion=motion, progress=False)
        tr.fit()
        got[weight] = tr.history[-1]["val_steadiness_m"]
    assert np.isfinite(got[0.0]) and got[300.0] < 0.7 * got[0.0], got


def _scorer(motion: MotionSet):
    from stlie.training.selection import WristVsHold
    from stlie.training.sequences import model_norm
    from stlie.training.trainer import PositionLoss

    norm, _ = model_norm(motion.format, motion.train)
    arm = PositionLoss(motion.format, norm)
    seqs = {"a": [norm.normalize(s).astype(np.float32) for s in motion.val], "b": [norm.normalize(s).astype(np.float32) for s in motion.train[:2]]}
    return WristVsHold(seqs, 9, 25.0, arm.positions, arm.wrists)


def test_the_selection_score_is_wrist_error_over_holding_at_the_best_pull_toward_it():
    """Holding scores 1 and so does a forecast worse than holding everywhere (pulled all the way back); extrapolating
    the last velocity on smooth motion scores below 1, and twice that velocity, pulled halfway back, scores about the same."""
    score = _scorer(_synthetic_motion())
    hold = lambda o, k: o[:, -1:].expand(-1, k, -1).clone()  # noqa: E731
    ramp = lambda o, k, g: o[:, -1:] + g * (o[:, -1:] - o[:, -2:-1]) * torch.arange(1, k + 1, dtype=torch.float32)[None, :, None]  # noqa: E731
    assert score(hold)[0] == pytest.approx(1.0, abs=1e-6)
    assert score(lambda o, k: hold(o, k) + 5.0)[0] == pytest.approx(1.0, abs=1e-6)
    velocity, per_source = score(lambda o, k: ramp(o, k, 1.0))
    assert set(per_source) == {"a", "b"} and velocity < 0.9
    assert score(lambda o, k: ramp(o, k, 2.0))[0] == pytest.approx(velocity, rel=0.01)  # on the grid: within a step
    short = score.ratios(lambda o, k: ramp(o, k, 1.0))["a"]
    assert short.shape == (9,) and short[0] < short[-1] <= 1.0  # velocity helps most at 80 ms


def test_checkpoints_chosen_by_the_selection_score_and_the_loss_pick_is_kept_beside_it(tmp_path):
    motion = _synthetic_motion()
    motion.train_sources, motion.val_sources = ["cmu"] * len(motion.train), ["cmu"] * len(motion.val)
    cfg = _tiny(tmp_path, model=ModelConfig(kind="dctmlp", window=8, width=16, blocks=2, dropout=0.0), steps=30, val_every=5,
                lr=3e-3, select_by="wrist_vs_hold")
    tr = Trainer(cfg, tmp_path, motion=motion, progress=False)
    tr.fit(max_steps=15)
    resumed = Trainer(cfg, tmp_path, motion=motion, progress=False)
    assert resumed.best_score == tr.best_score < 1.0
    resumed.fit()
    from stlie.checkpoint import load_checkpoint

    scores = [h["val_score"] for h in resumed.history]
    losses = [h["val_loss"] for h in resumed.history]
    assert load_checkpoint(tmp_path / "best.pt")["step"] == resumed.history[int(np.argmin(scores))]["step"]
    assert load_checkpoint(tmp_path / "best_val_loss.pt")["step"] == resumed.history[int(np.argmin(losses))]["step"]
    assert resumed.best_score == pytest.approx(min(scores))
    from stlie.commands.evaluate import _provenance

    line, info = _provenance(str(tmp_path / "best.pt"))  # the report gives the chosen step's own score and loss
    chosen = resumed.history[int(np.argmin(scores))]
    assert info["val_score"] == pytest.approx(chosen["val_score"]) and f"validation loss {chosen['val_loss']:.4f} there" in line


def test_selection_by_wrist_error_needs_arm_data():
    from stlie.errors import ConfigError

    with pytest.raises(ConfigError, match="select_by"):
        TrainConfig(name="x", data=DataConfig(kind="h36m"), select_by="wrist_vs_hold")
    with pytest.raises(ConfigError, match="select_by must be"):
        TrainConfig(name="x", select_by="best")


def test_posture_copies_turn_each_arm_rigidly_about_its_shoulder():
    from stlie.skeleton import ARM
    from stlie.training.sequences import posture_copies

    kp = np.repeat(ARM.rest_positions()[1:][None], 30, 0) + 0.05 * np.sin(np.arange(30) / 5.0)[:, None, None] * np.array([0, 1, 1, 0, 1, 1])[None, :, None]
    (name, turned), = posture_copies([("cmu/x", kp)], 1, 20.0, seed=3)
    assert name == "cmu/x/posture0"
    bones = lambda k: np.linalg.norm(k[:, [1, 2, 4, 5]] - k[:, [0, 1, 3, 4]], axis=-1)  # noqa: E731
    np.testing.assert_allclose(turned[:, [0, 3]], kp[:, [0, 3]])  # shoulders stay
    np.testing.assert_allclose(bones(turned), bones(kp), atol=1e-12)  # rigid: bone lengths kept
    for side in (0, 3):  # the same rotation over the whole take, of at most 20 degrees, and not none
        a, b = kp[:, side + 2] - kp[:, side], turned[:, side + 2] - turned[:, side]
        cos = np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
        assert np.all(cos >= np.cos(np.radians(20.0)) - 1e-9) and np.all(cos < 1 - 1e-6)
    with pytest.raises(Exception, match="posture_deg"):
        TrainConfig(name="x", data=DataConfig(posture_deg=120.0))


def test_ensemble_members_can_draw_from_their_own_mix_of_sources(tmp_path):
    motion = _synthetic_motion()
    motion.train_sources = ["cmu", "cmu", "generated", "generated", "generated"]
    cfg = _tiny(tmp_path, model=ModelConfig(kind="dctmlp", window=8, width=16, blocks=2, dropout=0.0, members=2), steps=4,
                member_source_weights=[{"cmu": 1.0}, {"generated": 1.0}])
    tr = Trainer(cfg, tmp_path, motion=motion, progress=False)
    first, second = (np.asarray(s.p) for s in tr.member_samplers)
    assert first[:2].sum() == pytest.approx(1.0) and second[2:].sum() == pytest.approx(1.0)
    batch = tr._train_batch(0).numpy()  # member 0's block, then member 1's: each window a slice of its own source's takes
    train = [tr.norm.normalize(s).astype(np.float32) for s in motion.train]
    of = lambda w: {i for i, s in enumerate(train) for k in range(len(s) - len(w) + 1) if np.array_equal(s[k : k + len(w)], w)}  # noqa: E731
    assert all(of(w) <= {0, 1} and of(w) for w in batch[: cfg.batch_size])
    assert all(of(w) <= {2, 3, 4} and of(w) for w in batch[cfg.batch_size :])
    tr.fit()
    assert np.isfinite(tr.history[-1]["train_loss"])
    from stlie.errors import ConfigError

    with pytest.raises(ConfigError, match="member_source_weights"):
        _tiny(tmp_path, model=ModelConfig(kind="dctmlp", members=2), member_source_weights=[{"cmu": 1.0}])
