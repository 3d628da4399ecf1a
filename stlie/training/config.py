"""Typed training configuration, loaded from ``configs/models/*.yaml``."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from stlie.config import CONFIG_DIR, load_dataclass
from stlie.errors import ConfigError


@dataclass
class DataConfig:
    kind: str = "arm"  #: "arm" (arm keypoints -> bone-to-bone so(3)) or "h36m" (expmap benchmark)
    rate_hz: float = 25.0  #: model rate; every source is resampled to it
    #: arm: CMU actions to use (takes whose arms do not move are skipped and reported)
    cmu_actions: list[str] = field(default_factory=lambda: ["basketball", "basketball_signal", "directing_traffic", "soccer", "jumping", "running", "walking"])
    assembly: bool = True  #: arm: also train on the assembly recordings (MIT licence)
    assembly_rate_hz: float = 30.0  #: the assembly data's rate is not stated upstream (see stlie.data.assembly)
    assembly_val_task: int = 4  #: hold this task out for validation
    mirror: bool = True  #: arm: add left/right mirrored copies of every training sequence
    #: arm: copies of each recorded training take (CMU, assembly) with each arm turned rigidly about
    #: its shoulder by a fixed random rotation of up to ``posture_deg`` degrees: the same motion
    #: from a neighbouring posture. Shares per source stay as ``source_weights`` says; 0: off.
    posture_copies: int = 0
    posture_deg: float = 15.0
    #: arm: minutes of project-generated operator motion (stlie.data.generated_motion, seeds 1..n; the
    #: bundled demo is seed 0 and never trained on); one extra minute (seed 1000) for validation
    generated_minutes: float = 0.0
    #: arm: share of training windows drawn from each source (cmu, assembly, generated), e.g.
    #: {cmu: 1, assembly: 1, generated: 1}; None draws in proportion to length (the generated
    #: motion, an hour of it, then outweighs the few minutes of real mocap)
    source_weights: dict[str, float] | None = None
    h36m_train: list[str] = field(default_factory=lambda: ["S1", "S6", "S7", "S8", "S9"])
    h36m_val: list[str] = field(default_factory=lambda: ["S11"])  #: never S5 (the test windows)


@dataclass
class ModelConfig:
    #: "sthrn" (the paper's network) or "dctmlp" (stlie.models.dctmlp, the feed-forward yardstick)
    kind: str = "sthrn"
    hidden_per_bone: int = 16
    recurrent_steps: int = 4
    window: int = 24  #: encoder frames; the model sees window + 1 frames (last = decoder seed)
    per_frame_weights: bool = False
    share_limb_weights: bool = True
    dropout: float = 0.1
    normalise_gates: bool = True
    decoder_hidden: int | None = None
    decoder_init: str = "mean"  #: "mean" (paper) or "last"; see stlie.models.sthrn.STHRNConfig
    decoder_velocity: bool = False
    residual: str = "position"  #: "position" (official code), "velocity" (ours) or "none" (paper); see stlie.models.sthrn.STHRNConfig
    # The paper's literal forms (defaults: ours); see stlie.models.sthrn.STHRNConfig:
    embedding: str = "frame"  #: "frame" (ours, official) or "bone" (paper: h0_{i,j} = W p_{i,j})
    temporal_state_reads: str = "previous"  #: "previous" (ours: h^{l-1}) or "current" (paper eqs. 10-11: h^l)
    init: str = "uniform"  #: encoder gates: "uniform" (ours) or "gaussian" (paper; N(0, init_std^2))
    init_std: float = 1.0  #: std of the "gaussian" init (1: the official code's torch.randn)
    # DCT-MLP only (stlie.models.dctmlp.DCTMLPConfig):
    width: int = 64  #: feature channels inside the blocks
    blocks: int = 16  #: temporal FC + LayerNorm blocks
    pass_horizon: int | None = None  #: frames per forward pass; None: the training horizon
    members: int = 1  #: networks averaged (an ensemble, each trained on its own loss); 1: one network


@dataclass
class TrainConfig:
    name: str
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    steps: int = 3000
    batch_size: int = 32
    lr: float = 1e-3
    lr_decay: float = 0.1  #: final lr factor (cosine); 1.0 keeps it constant as the paper
    horizon: int = 25  #: frames predicted in training (25 = 1 s at 25 Hz)
    max_horizon: int = 100  #: longest rollout allowed at inference
    loss: str = "bone_weighted"  #: or "l2"
    #: bone_weighted's weights (stlie.models.loss): "subtree" (ours: the lengths of every bone a
    #: rotation moves) or "paper" (eq. 15 per chain, with its (K+1-k) factor)
    loss_weights: str = "subtree"
    #: "squared" (ours, official: squared error) or "norm" (paper eq. 14: each rotation's error norm)
    loss_error: str = "squared"
    grad_clip: float = 5.0
    #: "uniform" (the paper: every predicted frame counts the same) or "inverse_zero_velocity":
    #: frame k's error divided by zero-velocity's mean error at k on the training windows, so
    #: the first 100 ms matter as much as the last (far larger) second-long errors.
    horizon_weighting: str = "uniform"
    input_noise: float = 0.0  #: std (normalised units) of noise added to observed frames in training
    #: Weight of the position-space loss: mean wrist and elbow distance (m) through the
    #: differentiable Lie -> positions map (standard bone lengths), beside the ``loss`` term.
    position_weight: float = 0.0
    #: Weight of the steadiness term: the forecast from the window shifted later by a random
    #: fraction of a frame (what the live loop sees on its next arrival) against the unshifted
    #: forecast at the same instants, wrist and elbow distance (m). Successive forecasts that
    #: disagree make the arm chase jumps (README, "Where the loop loses what the forecast gains").
    consistency_weight: float = 0.0
    #: An ensemble's (model.members > 1) position_weight per member, e.g. [10, 40]: members that
    #: weigh the position loss differently err differently, so their mean cancels more than
    #: seeds alone do. None: every member uses position_weight. Validation and checkpoint
    #: selection score the mean forecast with position_weight.
    member_position_weights: list[float] | None = None
    #: An ensemble's ``data.source_weights`` per member, e.g. [{cmu: 2, assembly: 1, generated: 1},
    #: {cmu: 1, assembly: 1, generated: 2}]: each member draws its batches from its own mix of
    #: sources. None: every member uses ``data.source_weights``.
    member_source_weights: list[dict[str, float]] | None = None
    #: Speed augmentation: each training window is resampled from the recording at a random
    #: speed factor in [1/time_scale, time_scale] (1.0: off).
    time_scale: float = 1.0
    #: Tracker-like input faults in training, on the observed frames only: probability per
    #: window of a held (repeated) frame run and of a one-frame jump.
    input_dropout: float = 0.0
    #: Probability per training window that its history is cut short: the first k observed
    #: frames (k uniform, at least MIN_HISTORY left) are replaced by the oldest kept one, as
    #: the runtime pads a history that has not yet filled the window (start-up, after a gap).
    #: A checkpoint trained with it forecasts from MIN_HISTORY frames; without, it holds until
    #: the window is full.
    short_history: float = 0.0
    #: After training, fit the calibrated shrinkage toward holding (stlie.models.shrinkage) on
    #: the validation windows and store it in the exported checkpoint.
    fit_shrinkage: bool = True
    weight_decay: float = 0.0
    #: Polyak (exponential moving) average of the weights, this decay per step (0: off). With it,
    #: validation, checkpoint selection and the exported model use the averaged weights; the
    #: optimiser keeps training the raw ones.
    ema_decay: float = 0.0
    seed: int = 0
    val_every: int = 250
    checkpoint_every: int = 250
    val_windows: int = 256
    #: What picks best.pt: ``val_loss`` (the training loss on ``val_windows`` validation windows)
    #: or ``wrist_vs_hold`` (arm data only: each validation source's wrist RMS error relative to
    #: holding the last pose at the evaluation's horizons, 80-1000 ms, each (source, horizon)
    #: taken at its best pull toward holding as the fitted shrinkage would, averaged; lower is
    #: better, 1 is no better than holding). The loss swings by a few percent between checks
    #: and does not rank checkpoints as the evaluation does (README, session 16).
    select_by: str = "val_loss"
    #: Frames rolled out for validation (checkpoint selection); None: the training horizon.
    #: Set it to the evaluation's longest horizon (Human3.6M: 25 = 1000 ms) to select for it;
    #: the validation loss is then a plain mean over those frames of the bone-weighted error.
    val_horizon: int | None = None
    threads: int = 0  #: torch threads per process; 0 keeps torch's default
    out_dir: str = "runs/default"
    #: Warm start: begin from this checkpoint's weights (and optimiser moments, if it has
    #: them) at step 0 of this config's schedule, e.g. a decaying-lr tail after a constant-lr
    #: run. Its model config and normalisation must equal this run's. Ignored on resume.
    init_from: str | None = None

    def __post_init__(self) -> None:
        if self.data.kind not in ("arm", "h36m"):
            raise ConfigError(f"data.kind must be 'arm' or 'h36m', not '{self.data.kind}'")
        if self.steps < 1 or self.batch_size < 1 or self.horizon < 1:
            raise ConfigError("steps, batch_size and horizon must be positive")
        if self.val_horizon is not None and self.val_horizon < 1:
            raise ConfigError(f"val_horizon must be a positive number of frames or null, not {self.val_horizon}")
        if self.model.kind not in ("sthrn", "dctmlp"):
            raise ConfigError(f"model.kind must be 'sthrn' or 'dctmlp', not '{self.model.kind}'")
        bad = [f"{k} = {v}" for k, v, ok in (
            ("grad_clip", self.grad_clip, self.grad_clip > 0), ("val_every", self.val_every, self.val_every >= 1),
            ("checkpoint_every", self.checkpoint_every, self.checkpoint_every >= 1), ("threads", self.threads, self.threads >= 0),
            ("input_dropout", self.input_dropout, 0.0 <= self.input_dropout <= 1.0), ("input_noise", self.input_noise, self.input_noise >= 0),
            ("short_history", self.short_history, 0.0 <= self.short_history <= 1.0),
            ("max_horizon", self.max_horizon, self.max_horizon >= self.horizon), ("model.window", self.model.window, self.model.window >= 2),
            ("model.dropout", self.model.dropout, 0.0 <= self.model.dropout < 1.0), ("lr", self.lr, self.lr > 0),
            ("ema_decay", self.ema_decay, 0.0 <= self.ema_decay < 1.0),
            ("consistency_weight", self.consistency_weight, self.consistency_weight >= 0),
            ("data.posture_copies", self.data.posture_copies, self.data.posture_copies >= 0),
            ("data.posture_deg", self.data.posture_deg, 0.0 <= self.data.posture_deg <= 90.0),
        ) if not ok]
        if bad:
            raise ConfigError(f"out of range: {', '.join(bad)} (grad_clip, lr > 0; val_every, checkpoint_every >= 1; threads >= 0; "
                              "input_dropout, short_history in [0, 1]; consistency_weight >= 0; max_horizon >= horizon; model.window >= 2; model.dropout, ema_decay in [0, 1); "
                              "data.posture_copies >= 0, data.posture_deg in [0, 90])")
        if self.member_position_weights is not None and (
                len(self.member_position_weights) != self.model.members or min(self.member_position_weights) < 0):
            raise ConfigError(f"member_position_weights needs one weight >= 0 per ensemble member (model.members = "
                              f"{self.model.members}), got {self.member_position_weights}")
        if self.member_source_weights is not None and (
                len(self.member_source_weights) != self.model.members or not all(isinstance(w, dict) for w in self.member_source_weights)):
            raise ConfigError(f"member_source_weights needs one source -> weight mapping per ensemble member (model.members = "
                              f"{self.model.members}), got {self.member_source_weights}")
        if self.model.members < 1:
            raise ConfigError(f"model.members is the number of networks averaged, at least 1, not {self.model.members}")
        if self.model.members > 1 and (self.model.kind != "dctmlp" or self.consistency_weight > 0):
            raise ConfigError("an ensemble (model.members > 1) is a DCT-MLP option, without consistency_weight")
        if self.time_scale < 1.0:
            raise ConfigError(f"time_scale is a factor >= 1 (windows are resampled at speeds 1/f..f), not {self.time_scale}")
        if self.select_by not in ("val_loss", "wrist_vs_hold"):
            raise ConfigError(f"select_by must be 'val_loss' or 'wrist_vs_hold', not '{self.select_by}'")
        if self.select_by == "wrist_vs_hold" and self.data.kind != "arm":
            raise ConfigError("select_by: wrist_vs_hold scores wrist positions and needs the arm data (data.kind: arm); use val_loss")
        if self.loss not in ("bone_weighted", "l2"):
            raise ConfigError(f"loss must be 'bone_weighted' or 'l2', not '{self.loss}'")
        if self.loss_weights not in ("subtree", "paper") or self.loss_error not in ("squared", "norm"):
            raise ConfigError(f"loss_weights must be 'subtree' or 'paper' and loss_error 'squared' or 'norm', "
                              f"not '{self.loss_weights}' / '{self.loss_error}'")

    def to_dict(self) -> dict:
        return asdict(self)


def resolve_train_config(path: str | os.PathLike) -> Path:
    """A training config's file: ``path`` itself, else the shipped copy it names.

    ``configs/models/arm_dctmlp.yaml``, ``models/arm_dctmlp.yaml`` and ``arm_dctmlp`` all find the
    shipped config from any directory (an installed wheel has no ``configs/`` beside the user).
    An unknown name lists the shipped ones.
    """
    p = Path(path)
    if p.is_file() or p.is_absolute():
        return p
    parts = p.parts[1:] if p.parts and p.parts[0] == "configs" else p.parts
    rel = Path(*parts) if parts else p
    names = [rel, rel.with_name(rel.name + ".yaml")] if rel.suffix != ".yaml" else [rel]
    for name in names:
        for cand in (CONFIG_DIR / name, CONFIG_DIR / "models" / name):
            if cand.is_file():
                return cand
    if len(p.parts) == 1:  # a bare name that is not shipped
        shipped = ", ".join(sorted(q.stem for q in (CONFIG_DIR / "models").glob("*.yaml")))
        raise ConfigError(f"no training config {str(path)!r}: not a file, and not a shipped config (shipped: {shipped})")
    return p  # load_yaml names the missing file


def load_train_config(path: str | os.PathLike) -> TrainConfig:
    """A :class:`TrainConfig` from YAML: a file, or a shipped config by path or name (:func:`resolve_train_config`)."""
    return load_dataclass(TrainConfig, resolve_train_config(path))
