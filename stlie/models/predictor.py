"""One predictor interface for every method: observed window in, future frames out.

``predict(window, horizon)`` takes raw frames ``(T, D)`` of a motion format (radians; see
``stlie.features``) and returns ``(horizon, D)`` at the format's model rate. Methods are
chosen by name: ``none`` (= zero velocity, no compensation), ``constant_velocity``,
``damped_velocity`` and ``sthrn`` (a trained checkpoint; the bundled ``arm_sthrn`` by default).
Single-window ST-HRN predictions (the runtime's) run on the NumPy forward pass where the model
allows it (``stlie.models.sthrn_numpy``: the same numbers to float32 rounding, 2x faster at
batch 1); batches run in torch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from stlie.checkpoint import load_checkpoint
from stlie.data.normalization import NormStats
from stlie.errors import CheckpointError, PoseError
from stlie.features import MotionFormat, get_format
from stlie.models import baselines, sthrn_numpy
from stlie.models.sthrn import STHRN, STHRNConfig


def _check_window(window: np.ndarray, fmt: MotionFormat, need: int) -> np.ndarray:
    window = np.asarray(window, dtype=np.float64)
    if window.ndim != 2 or window.shape[1] != fmt.dim:
        raise PoseError(f"{fmt.name} windows need shape (frames, {fmt.dim}), got {window.shape}")
    if window.shape[0] < need:
        raise PoseError(f"window has {window.shape[0]} frames; this predictor needs at least {need} (wait for more history)")
    if not np.all(np.isfinite(window)):
        raise PoseError("window contains NaN or infinite values; the frames must be cleaned or interpolated first")
    return window


@dataclass
class BaselinePredictor:
    name: str
    format: MotionFormat
    damping: float = 1.0
    min_window: int = 2
    rate_hz: float = 25.0

    def predict(self, window: np.ndarray, horizon: int) -> np.ndarray:
        need = 1 if self.name == "none" else 2
        window = _check_window(window, self.format, need)
        if horizon < 1:
            raise PoseError(f"horizon must be at least 1 frame, got {horizon}")
        if self.name == "none":
            return baselines.zero_velocity(window, horizon)
        r = self.format.rot_start
        rot = baselines.damped_velocity(window[:, r:], horizon, self.damping)
        pos = baselines.zero_velocity(window[:, :r], horizon)
        return np.concatenate([pos, rot], axis=1)


@dataclass
class STHRNPredictor:
    model: STHRN
    format: MotionFormat
    norm: NormStats
    rate_hz: float
    trained_horizon: int
    max_horizon: int
    name: str = "sthrn"
    info: dict = field(default_factory=dict)
    #: "auto" (NumPy for single windows where the model allows it), "numpy" or "torch"
    engine: str = "auto"
    _numpy: sthrn_numpy.NumpySTHRN | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.engine not in ("auto", "numpy", "torch"):
            raise ValueError(f"engine must be 'auto', 'numpy' or 'torch', not {self.engine!r}")
        if self.engine == "numpy" and not sthrn_numpy.supports(self.model):
            raise ValueError("engine 'numpy' needs encoder weights shared across frames; use 'torch' or 'auto' for this model")
        if self.engine != "torch" and sthrn_numpy.supports(self.model):
            self._numpy = sthrn_numpy.NumpySTHRN(self.model)  # a snapshot: the weights are frozen from here

    @property
    def min_window(self) -> int:
        return self.model.cfg.window + 1

    def predict(self, window: np.ndarray, horizon: int) -> np.ndarray:
        window = _check_window(window, self.format, self.min_window)
        if not 1 <= horizon <= self.max_horizon:
            raise PoseError(f"horizon {horizon} frames is outside 1..{self.max_horizon} (trained on {self.trained_horizon}); lower the latency or retrain with a longer horizon")
        window = window[None, -self.min_window :]
        if self._numpy is None:
            return self.predict_batch(window, horizon)[0]
        z = self.norm.normalize(window).astype(np.float32)
        return self.norm.unnormalize(self._numpy(z, horizon).astype(np.float64))[0]

    @torch.no_grad()
    def predict_batch(self, windows: np.ndarray, horizon: int) -> np.ndarray:
        """(B, T, D) raw -> (B, horizon, D) raw; T must equal min_window."""
        z = self.norm.normalize(windows)
        x = torch.as_tensor(z, dtype=torch.float32)
        y = self.model(x, horizon).double().numpy()
        return self.norm.unnormalize(y)


def load_sthrn(checkpoint: str = "arm_sthrn", expect_format: str | None = None, engine: str = "auto") -> STHRNPredictor:
    ck = load_checkpoint(checkpoint)
    fmt = get_format(ck["format"]["format"])
    if list(ck["format"]["bones"]) != list(fmt.skeleton.bone_joints):
        raise CheckpointError(f"checkpoint {checkpoint} was trained on bones {ck['format']['bones']} but the {fmt.name} skeleton has {list(fmt.skeleton.bone_joints)}; retrain it")
    if expect_format is not None and fmt.name != expect_format:
        raise CheckpointError(f"checkpoint {checkpoint} predicts '{fmt.name}' motion but '{expect_format}' is needed here; use a checkpoint trained on {expect_format}")
    cfg = STHRNConfig.from_dict(ck["model_config"])
    model = STHRN(cfg)
    try:
        model.load_state_dict(ck["model_state"])
    except RuntimeError as exc:
        raise CheckpointError(f"checkpoint {checkpoint} does not match its own model config: {exc}") from exc
    model.eval()
    norm = NormStats.from_dict(ck["norm"])
    if norm.dims_used.size != cfg.input_dim:
        raise CheckpointError(f"checkpoint {checkpoint}: normalisation keeps {norm.dims_used.size} dims but the model reads {cfg.input_dim}")
    return STHRNPredictor(model, fmt, norm, float(ck["rate_hz"]), int(ck["horizon"]), int(ck.get("max_horizon", 4 * ck["horizon"])), info=ck.get("data", {}), engine=engine)


METHODS = ("none", "constant_velocity", "damped_velocity", "sthrn")


def make_predictor(method: str, fmt: str = "arm_lie", checkpoint: str | None = None, rate_hz: float = 25.0, engine: str = "auto"):
    """Build a predictor by name. ``sthrn`` loads ``checkpoint`` (default: the bundled arm model); ``engine``: see STHRNPredictor."""
    f = get_format(fmt)
    if method in ("none", "zero_velocity"):
        return BaselinePredictor("none", f, rate_hz=rate_hz, min_window=1)
    if method == "constant_velocity":
        return BaselinePredictor(method, f, 1.0, rate_hz=rate_hz)
    if method == "damped_velocity":
        return BaselinePredictor(method, f, 0.8, rate_hz=rate_hz)
    if method == "sthrn":
        return load_sthrn(checkpoint or "arm_sthrn", expect_format=fmt, engine=engine)
    raise PoseError(f"unknown method '{method}'; choose one of {', '.join(METHODS)}")
