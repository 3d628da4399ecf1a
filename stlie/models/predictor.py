"""Predictors: observed window in, future frames out, one protocol for every method.

``predict(window, horizon)`` takes raw frames ``(T, D)`` of a motion format (radians; see
``stlie.features``) and returns ``(horizon, D)`` at the format's model rate. Every predictor
also says ``name``, ``format``, ``rate_hz``, ``min_window`` (frames it needs), ``max_horizon``
and ``holds`` (True when its forecast is the last frame itself, so callers may skip the work);
optionally ``min_history``, fewer frames than ``min_window`` from which it already forecasts
(learned models trained with ``short_history`` edge-pad such a window).

Learned predictors wrap a checkpoint of any model kind in :data:`MODEL_KINDS` (ST-HRN, the
DCT-MLP). Single-window predictions (the runtime's) run a NumPy forward pass where the model
has one (the same numbers to float32 rounding, no torch dispatch per layer); batches run in
torch. Methods are chosen by name through :mod:`stlie.models.registry`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch

from stlie.checkpoint import load_checkpoint
from stlie.data.normalization import NormStats
from stlie.errors import CheckpointError, PoseError
from stlie.features import MotionFormat, get_format
from stlie.models import baselines, sthrn_numpy
from stlie.models.dctmlp import DCTMLP, DCTMLPConfig, NumpyDCTMLP, build_dctmlp
from stlie.models.shrinkage import Shrinkage
from stlie.models.sthrn import STHRN, STHRNConfig


class Predictor(Protocol):
    name: str
    format: MotionFormat
    rate_hz: float
    min_window: int
    max_horizon: int
    holds: bool

    def predict(self, window: np.ndarray, horizon: int) -> np.ndarray: ...


def check_window(window: np.ndarray, fmt: MotionFormat, need: int) -> np.ndarray:
    window = np.asarray(window, dtype=np.float64)
    if window.ndim != 2 or window.shape[1] != fmt.dim:
        raise PoseError(f"{fmt.name} windows need shape (frames, {fmt.dim}), got {window.shape}")
    if window.shape[0] < need:
        raise PoseError(f"window has {window.shape[0]} frames; this predictor needs at least {need} (wait for more history)")
    if not np.all(np.isfinite(window)):
        raise PoseError("window contains NaN or infinite values; the frames must be cleaned or interpolated first")
    return window


#: Frames a model trained with ``short_history`` needs before it forecasts (0.2 s at 25 Hz: a
#: velocity and an acceleration); shorter histories hold the pose.
MIN_HISTORY = 5


def pad_history(window: np.ndarray, frames: int) -> np.ndarray:
    """(n, D) -> (frames, D): a history shorter than the model's window, edge-padded at its
    start with its oldest frame (the operator read as still before tracking began)."""
    missing = frames - len(window)
    return window if missing <= 0 else np.concatenate([np.repeat(window[:1], missing, axis=0), window])


@dataclass
class BaselinePredictor:
    """Zero velocity (damping None) or damped velocity on the rotation group (damping 1 = constant)."""

    name: str
    format: MotionFormat
    damping: float | None = None
    rate_hz: float = 25.0
    max_horizon: int = 10**6

    @property
    def holds(self) -> bool:
        return self.damping is None

    @property
    def min_window(self) -> int:
        return 1 if self.holds else 2

    def predict(self, window: np.ndarray, horizon: int) -> np.ndarray:
        window = check_window(window, self.format, self.min_window)
        if horizon < 1:
            raise PoseError(f"horizon must be at least 1 frame, got {horizon}")
        if self.holds:
            return baselines.zero_velocity(window, horizon)
        r = self.format.rot_start
        rot = baselines.damped_velocity(window[:, r:], horizon, self.damping)
        pos = baselines.zero_velocity(window[:, :r], horizon)
        return np.concatenate([pos, rot], axis=1)


@dataclass(frozen=True)
class ModelKind:
    """How to rebuild one kind of trained model from its checkpoint."""

    config: type
    model: object  #: config -> the network
    numpy_pass: object = None  #: model -> callable(z (1, T, D) float32, horizon) or None where unsupported


def _sthrn_numpy(model: STHRN):
    return sthrn_numpy.NumpySTHRN(model) if sthrn_numpy.supports(model) else None


def _dctmlp_numpy(model: DCTMLP):  # or an ensemble of them
    np_model = NumpyDCTMLP(model)
    return lambda z, horizon: np_model(z[0], horizon)[None]


#: Trained model kinds: checkpoint ``model_kind`` -> how to build it. Old checkpoints without the key are ST-HRN.
MODEL_KINDS: dict[str, ModelKind] = {
    "sthrn": ModelKind(STHRNConfig, STHRN, _sthrn_numpy),
    "dctmlp": ModelKind(DCTMLPConfig, build_dctmlp, _dctmlp_numpy),
}


@dataclass
class LearnedPredictor:
    model: torch.nn.Module
    format: MotionFormat
    norm: NormStats
    rate_hz: float
    trained_horizon: int
    max_horizon: int
    name: str = "sthrn"
    info: dict = field(default_factory=dict)
    #: "auto" (NumPy for single windows where the model allows it), "numpy" or "torch"
    engine: str = "auto"
    #: calibrated pull toward holding the last pose (None: the raw forecast)
    shrinkage: Shrinkage | None = None
    holds: bool = False
    #: frames needed before it forecasts (shorter windows are edge-padded); None: a full window.
    #: Set for checkpoints trained with ``short_history``.
    history_frames: int | None = None
    _numpy: object = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.engine not in ("auto", "numpy", "torch"):
            raise ValueError(f"engine must be 'auto', 'numpy' or 'torch', not {self.engine!r}")
        if self.engine != "torch":
            self._numpy = MODEL_KINDS[self.kind].numpy_pass(self.model)  # a snapshot: the weights are frozen from here
            if self._numpy is None and self.engine == "numpy":
                raise ValueError("engine 'numpy' needs encoder weights shared across frames; use 'torch' or 'auto' for this model")

    @property
    def kind(self) -> str:
        return getattr(self.model, "kind", "sthrn")

    @property
    def min_window(self) -> int:
        """Frames the model reads."""
        return self.model.cfg.window + 1

    @property
    def min_history(self) -> int:
        """Frames it needs before it forecasts (the runtime holds until then)."""
        return min(self.history_frames or self.min_window, self.min_window)

    def predict(self, window: np.ndarray, horizon: int) -> np.ndarray:
        window = pad_history(check_window(window, self.format, self.min_history), self.min_window)
        if not 1 <= horizon <= self.max_horizon:
            raise PoseError(f"horizon {horizon} frames is outside 1..{self.max_horizon} (trained on {self.trained_horizon}); lower the latency or retrain with a longer horizon")
        window = window[None, -self.min_window :]
        if self._numpy is None:
            return self.predict_batch(window, horizon)[0]
        z = self.norm.normalize(window).astype(np.float32)
        pred = self.norm.unnormalize(np.asarray(self._numpy(z, horizon), dtype=np.float64))
        return self._shrink(window, pred)[0]

    @torch.no_grad()
    def predict_batch(self, windows: np.ndarray, horizon: int) -> np.ndarray:
        """(B, T, D) raw -> (B, horizon, D) raw; T must equal min_window."""
        z = self.norm.normalize(windows)
        x = torch.as_tensor(z, dtype=torch.float32)
        y = self.model(x, horizon).double().numpy()
        return self._shrink(windows, self.norm.unnormalize(y))

    def _shrink(self, windows: np.ndarray, pred: np.ndarray) -> np.ndarray:
        return pred if self.shrinkage is None else self.shrinkage.apply(windows, pred)

    def without_shrinkage(self) -> "LearnedPredictor":
        return LearnedPredictor(self.model, self.format, self.norm, self.rate_hz, self.trained_horizon, self.max_horizon,
                                f"{self.name}_raw", self.info, self.engine, None, history_frames=self.history_frames)


#: Older name, kept for callers that type-check against it.
STHRNPredictor = LearnedPredictor


def load_learned(checkpoint: str, expect_format: str | None = None, engine: str = "auto", name: str | None = None,
                 expect_kind: str | None = None, shrink: bool = True) -> LearnedPredictor:
    ck = load_checkpoint(checkpoint)
    kind = ck.get("model_kind", "sthrn")
    if kind not in MODEL_KINDS:
        raise CheckpointError(f"checkpoint {checkpoint} holds a '{kind}' model; this version knows {', '.join(MODEL_KINDS)}")
    if expect_kind is not None and kind != expect_kind:
        raise CheckpointError(f"checkpoint {checkpoint} holds a '{kind}' model, not '{expect_kind}'; use --method {kind} with it")
    fmt = get_format(ck["format"]["format"])
    if list(ck["format"]["bones"]) != list(fmt.skeleton.bone_joints):
        raise CheckpointError(f"checkpoint {checkpoint} was trained on bones {ck['format']['bones']} but the {fmt.name} skeleton has {list(fmt.skeleton.bone_joints)}; retrain it")
    if expect_format is not None and fmt.name != expect_format:
        raise CheckpointError(f"checkpoint {checkpoint} predicts '{fmt.name}' motion but '{expect_format}' is needed here; use a checkpoint trained on {expect_format}")
    spec = MODEL_KINDS[kind]
    cfg = spec.config.from_dict(ck["model_config"])
    model = spec.model(cfg)
    try:
        model.load_state_dict(ck["model_state"])
    except RuntimeError as exc:
        raise CheckpointError(f"checkpoint {checkpoint} does not match its own model config: {exc}") from exc
    model.eval()
    norm = NormStats.from_dict(ck["norm"])
    if norm.dims_used.size != cfg.input_dim:
        raise CheckpointError(f"checkpoint {checkpoint}: normalisation keeps {norm.dims_used.size} dims but the model reads {cfg.input_dim}")
    shrinkage = Shrinkage.from_dict(ck["shrinkage"]) if shrink and ck.get("shrinkage") else None
    return LearnedPredictor(model, fmt, norm, float(ck["rate_hz"]), int(ck["horizon"]), int(ck.get("max_horizon", 4 * ck["horizon"])),
                            name=name or kind, info=ck.get("data", {}), engine=engine, shrinkage=shrinkage,
                            history_frames=ck.get("min_history"))


def load_sthrn(checkpoint: str = "arm_sthrn", expect_format: str | None = None, engine: str = "auto") -> LearnedPredictor:
    return load_learned(checkpoint, expect_format, engine, name="sthrn", expect_kind="sthrn")


def make_predictor(method: str, fmt: str = "arm_lie", checkpoint: str | None = None, rate_hz: float = 25.0, engine: str = "auto", **kw):
    """Build a predictor by method name (see :mod:`stlie.models.registry`)."""
    from stlie.models.registry import make_predictor as _make

    return _make(method, fmt, checkpoint=checkpoint, rate_hz=rate_hz, engine=engine, **kw)


def methods() -> tuple[str, ...]:
    from stlie.models.registry import METHODS

    return tuple(METHODS)
