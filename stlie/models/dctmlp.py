"""DCT-MLP: a small feed-forward forecaster over the DCT of the observed window.

The idea is siMLPe's (Guo et al., WACV 2023): no recurrence, a discrete cosine transform
along time, fully connected layers that mix time (in the DCT domain) and features, layer
normalisation, and a residual from the last observed frame. Written here from that
description for the project's representation (normalised bone-to-bone so(3) vectors).

Layout, per window of N observed frames x_1..x_N and a forecast of H frames:

1. Pad the window with H copies of x_N and subtract x_N: the sequence a holding predictor
   would produce, relative to the current pose (LTD's padding, so one DCT basis covers
   past and future).
2. DCT-II along time (L = N + H), a feature FC (D -> C), ``blocks`` residual blocks of
   [temporal FC (L -> L) in the DCT domain, LayerNorm over C], a feature FC (C -> D).
3. Inverse DCT; frames N+1..N+H plus x_N are the forecast.

The output FC starts at zero, so an untrained model holds the last pose (zero velocity):
training learns what to add to "no compensation", never worse at step 0. Horizons longer
than H are rolled out by feeding forecasts back as observations.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from stlie.errors import PoseError


@dataclass
class DCTMLPConfig:
    input_dim: int  #: D numbers per frame
    window: int = 24  #: as ST-HRN: the model reads window + 1 frames
    horizon: int = 32  #: H frames produced per pass; longer horizons roll out
    width: int = 64  #: C, feature channels inside the blocks
    blocks: int = 16  #: temporal FC + LayerNorm blocks
    dropout: float = 0.0
    #: Dims the model never moves (constant in training: the x component of a minimal
    #: rotation); they keep the last frame's value, as unsupervised outputs must not drift.
    frozen_dims: list[int] = field(default_factory=list)
    #: Independently initialised networks whose forecasts are averaged (1: a single network). Each is
    #: trained on its own loss (the same batches), so their errors differ where the data leave the fit
    #: open, and the average cancels part of them.
    members: int = 1

    def __post_init__(self) -> None:
        if self.members < 1:
            raise ValueError(f"members must be at least 1, not {self.members}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "DCTMLPConfig":
        return cls(**d)

    @property
    def observed(self) -> int:
        return self.window + 1


def dct_matrix(n: int) -> np.ndarray:
    """Orthonormal DCT-II matrix (n, n): coefficients = M @ x along time; its transpose inverts."""
    k = np.arange(n)[:, None]
    t = np.arange(n)[None, :]
    m = np.sqrt(2.0 / n) * np.cos(np.pi * (2 * t + 1) * k / (2 * n))
    m[0] /= np.sqrt(2.0)
    return m


class _Block(nn.Module):
    """x + LayerNorm_C(T x): one temporal mix in the DCT domain."""

    def __init__(self, length: int, width: int, dropout: float):
        super().__init__()
        self.temporal = nn.Linear(length, length)
        nn.init.xavier_uniform_(self.temporal.weight, gain=1e-2)  # near-identity blocks at the start (siMLPe uses a tiny gain too)
        nn.init.zeros_(self.temporal.bias)
        self.norm = nn.LayerNorm(width)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [B, L, C]
        y = self.temporal(x.transpose(1, 2)).transpose(1, 2)
        return x + self.drop(self.norm(y))


class DCTMLP(nn.Module):
    kind = "dctmlp"

    def __init__(self, cfg: DCTMLPConfig):
        super().__init__()
        self.cfg = cfg
        L = cfg.observed + cfg.horizon
        self.register_buffer("dct", torch.tensor(dct_matrix(L), dtype=torch.float32), persistent=False)
        self.inp = nn.Linear(cfg.input_dim, cfg.width)
        self.blocks = nn.ModuleList(_Block(L, cfg.width, cfg.dropout) for _ in range(cfg.blocks))
        self.out = nn.Linear(cfg.width, cfg.input_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        moving = torch.ones(cfg.input_dim)
        moving[list(cfg.frozen_dims)] = 0.0
        self.register_buffer("moving", moving, persistent=False)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def one_pass(self, observed: torch.Tensor) -> torch.Tensor:
        """[B, N, D] (N = window + 1) -> [B, H, D]."""
        N, H = self.cfg.observed, self.cfg.horizon
        last = observed[:, -1:]
        rel = torch.cat([observed[:, -N:], last.expand(-1, H, -1)], dim=1) - last  # [B, L, D]
        z = self.inp(self.dct @ rel)
        for block in self.blocks:
            z = block(z)
        y = self.dct.T @ (self.out(z) * self.moving)
        return y[:, N:] + last

    def forward(self, observed: torch.Tensor, horizon: int) -> torch.Tensor:
        if observed.dim() != 3 or observed.shape[-1] != self.cfg.input_dim:
            raise PoseError(f"DCT-MLP expects [batch, frames, {self.cfg.input_dim}], got {tuple(observed.shape)}")
        if observed.shape[1] < self.cfg.observed:
            raise PoseError(f"DCT-MLP needs {self.cfg.observed} observed frames, got {observed.shape[1]}")
        outs, seen, made = [], observed, 0
        while made < horizon:
            y = self.one_pass(seen)
            outs.append(y)
            made += y.shape[1]
            seen = torch.cat([seen, y], dim=1)[:, -self.cfg.observed :]
        return torch.cat(outs, dim=1)[:, :horizon]


class DCTMLPEnsemble(nn.Module):
    """``members`` DCT-MLPs, the forecast their mean (in the normalised so(3) space the members share)."""

    kind = "dctmlp"

    def __init__(self, cfg: DCTMLPConfig):
        super().__init__()
        self.cfg = cfg
        one = DCTMLPConfig(**{**cfg.to_dict(), "members": 1})
        self.members = nn.ModuleList(DCTMLP(one) for _ in range(cfg.members))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def forward(self, observed: torch.Tensor, horizon: int, each: bool = False, split: bool = False) -> torch.Tensor:
        """[B, N, D] -> the mean forecast [B, horizon, D], or with ``each`` every member's, [M, B, horizon, D].

        With ``split`` the batch is M windows sets, one per member (training: each its own batches), and
        member i forecasts only the i-th B / M windows: [M, B / M, horizon, D].
        """
        if split:
            if len(observed) % len(self.members):
                raise PoseError(f"a split batch needs a multiple of {len(self.members)} windows, got {len(observed)}")
            return torch.stack([m(x, horizon) for m, x in zip(self.members, observed.chunk(len(self.members)))])
        out = torch.stack([m(observed, horizon) for m in self.members])
        return out if each else out.mean(0)


def build_dctmlp(cfg: DCTMLPConfig) -> nn.Module:
    """The network a config describes: one DCT-MLP, or an ensemble of ``cfg.members``."""
    return DCTMLP(cfg) if cfg.members == 1 else DCTMLPEnsemble(cfg)


class NumpyDCTMLP:
    """The same forward pass in NumPy for single windows (the runtime's path): no torch dispatch per layer.

    The DCT, the input FC and the zero-padding are folded into one matrix per case where
    they are linear, which they are up to the first LayerNorm. It computes in float32, the
    precision the model was trained in (within 1e-6 of torch's pass; float64 took 1.5x as long).
    """

    def __init__(self, model: DCTMLP | DCTMLPEnsemble, dtype=np.float32):
        cfg = model.cfg
        self.cfg = cfg
        self.dtype = dtype
        #: an ensemble's members, each its own NumPy pass (the forecast their mean); None: this is one network
        self.ensemble = [NumpyDCTMLP(m, dtype) for m in model.members] if isinstance(model, DCTMLPEnsemble) else None
        if self.ensemble is not None:
            return  # the per-network arrays below live in the members
        g = lambda t: t.detach().double().numpy()  # noqa: E731
        self.dct = g(model.dct)
        self.w_in, self.b_in = g(model.inp.weight).T, g(model.inp.bias)
        self.blocks = [(g(b.temporal.weight), g(b.temporal.bias)[:, None], g(b.norm.weight), g(b.norm.bias), b.norm.eps) for b in model.blocks]
        self.w_out, self.b_out = g(model.out.weight).T * g(model.moving), g(model.out.bias) * g(model.moving)
        # dct @ [x; last...] - last, only the observed part varies: fold the padding into dct columns.
        N, H = cfg.observed, cfg.horizon
        self.dct_obs = self.dct[:, :N].copy()
        self.dct_obs[:, N - 1] += self.dct[:, N:].sum(axis=1)
        self.dct_ones = self.dct.sum(axis=1)  # coefficient of the constant "last" subtracted everywhere
        self.dct_tail = np.ascontiguousarray(self.dct[:, N:].T)
        c = lambda a: np.asarray(a, dtype=dtype)  # noqa: E731 - folded in float64, then cast once
        self.dct_obs, self.dct_ones, self.dct_tail = c(self.dct_obs), c(self.dct_ones), c(self.dct_tail)
        self.w_in, self.b_in, self.w_out, self.b_out = c(self.w_in), c(self.b_in), c(self.w_out), c(self.b_out)
        self.blocks = [(c(w), c(b), c(gamma), c(beta), dtype(eps)) for w, b, gamma, beta, eps in self.blocks]

    def one_pass(self, obs: np.ndarray) -> np.ndarray:
        """(N, D) -> (H, D)."""
        last = obs[-1]
        c = self.dct_obs @ obs - self.dct_ones[:, None] * last[None, :]
        z = c @ self.w_in + self.b_in
        inv_c = 1.0 / z.shape[1]
        red = np.add.reduce  # LayerNorm by bare sums (ndarray.mean's wrapper costs as much as the sum), in place
        for w, b, gamma, beta, eps in self.blocks:
            y = w @ z
            y += b
            y -= red(y, axis=1, keepdims=True) * inv_c
            s = red(y * y, axis=1, keepdims=True)
            s *= inv_c
            s += eps
            y /= np.sqrt(s, out=s)
            y *= gamma
            y += beta
            z += y  # z is this pass's own array (from the input FC)
        y = self.dct_tail @ (z @ self.w_out + self.b_out)
        return y + last

    def __call__(self, observed: np.ndarray, horizon: int) -> np.ndarray:
        if self.ensemble is not None:
            return np.mean([m(observed, horizon) for m in self.ensemble], axis=0)
        seen, outs, made = np.asarray(observed, dtype=self.dtype), [], 0
        while made < horizon:
            y = self.one_pass(seen[-self.cfg.observed :])
            outs.append(y)
            made += len(y)
            seen = np.concatenate([seen, y])
        return np.concatenate(outs)[:horizon]


def parameters_for(cfg: DCTMLPConfig) -> int:
    L = cfg.observed + cfg.horizon
    one = (cfg.input_dim + 1) * cfg.width + cfg.blocks * (L * L + L + 2 * cfg.width) + (cfg.width + 1) * cfg.input_dim
    return cfg.members * one


__all__ = ["DCTMLP", "DCTMLPConfig", "DCTMLPEnsemble", "NumpyDCTMLP", "build_dctmlp", "dct_matrix", "parameters_for"]
