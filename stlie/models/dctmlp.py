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


def _roll_out(one_pass, observed: torch.Tensor, horizon: int, keep: int) -> torch.Tensor:
    """[B, N, D] -> [B, horizon, D]: passes of H frames, each fed back as observations (the last ``keep`` frames)."""
    outs, seen, made = [], observed, 0
    while made < horizon:
        y = one_pass(seen)
        outs.append(y)
        made += y.shape[1]
        seen = torch.cat([seen, y], dim=1)[:, -keep:]
    return torch.cat(outs, dim=1)[:, :horizon]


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
        return _roll_out(self.one_pass, observed, horizon, self.cfg.observed)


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
        if each:
            return torch.stack([m(observed, horizon) for m in self.members])
        # the mean forecast; past one pass (H frames) the mean is fed back, as the NumPy pass does
        return _roll_out(lambda seen: torch.stack([m.one_pass(seen) for m in self.members]).mean(0), observed, horizon, self.cfg.observed)


def build_dctmlp(cfg: DCTMLPConfig) -> nn.Module:
    """The network a config describes: one DCT-MLP, or an ensemble of ``cfg.members``."""
    return DCTMLP(cfg) if cfg.members == 1 else DCTMLPEnsemble(cfg)


class NumpyDCTMLP:
    """The same forward pass in NumPy for single windows (the runtime's path): no torch dispatch per layer.

    The DCT, the input FC and the zero-padding are folded into one matrix per case where
    they are linear, which they are up to the first LayerNorm. It computes in float32, the
    precision the model was trained in (within 1e-6 of torch's pass; float64 took 1.5x as long).

    An ensemble's members run side by side: their activations are one (M, L, C) array, so each
    block's LayerNorm is one set of NumPy calls for all members (the calls, not the arithmetic,
    are most of a block's time at this size), and only the temporal products are per member.
    """

    def __init__(self, model: DCTMLP | DCTMLPEnsemble, dtype=np.float32):
        cfg = model.cfg
        self.cfg = cfg
        self.dtype = dtype
        nets = list(model.members) if isinstance(model, DCTMLPEnsemble) else [model]
        M = self.members = len(nets)
        g = lambda t: t.detach().double().numpy()  # noqa: E731
        dct = g(nets[0].dct)  # one basis for every member (it depends on L only)
        # dct @ [x; last...] - last, only the observed part varies: fold the padding into dct columns.
        N = cfg.observed
        dct_obs = dct[:, :N].copy()
        dct_obs[:, N - 1] += dct[:, N:].sum(axis=1)
        c = lambda a: np.ascontiguousarray(a, dtype=dtype)  # noqa: E731 - folded in float64, then cast once
        self.dct_obs, self.dct_ones, self.dct_tail = c(dct_obs), c(dct.sum(axis=1)), c(dct[:, N:].T)
        # input FC of every member as one (D, M * C) product; its columns split into (M, C) per frame
        self.w_in = c(np.concatenate([g(m.inp.weight).T for m in nets], axis=1))
        self.b_in = c(np.concatenate([g(m.inp.bias) for m in nets]))
        # Per block: the temporal weights of each member, gamma and beta (M, 1, C) and eps. The temporal
        # bias is left out: constant along C, it is exactly what the LayerNorm's mean removes. And
        # (y - mean) / sqrt(sum_sq / C + eps) = sqrt(C) (y - mean) / sqrt(sum_sq + C eps): sqrt(C) goes into gamma.
        self.blocks = []
        C = cfg.width
        for k in range(cfg.blocks):
            bl = [m.blocks[k] for m in nets]  # one config: every member's LayerNorm has the same eps
            self.blocks.append(([c(g(b.temporal.weight)) for b in bl], c(np.stack([g(b.norm.weight)[None] for b in bl]) * np.sqrt(C)),
                                c(np.stack([g(b.norm.bias)[None] for b in bl])), dtype(C * bl[0].norm.eps)))
        # output FC averaged over members: mean_m (z_m @ W_m + b_m) = [z_1 .. z_M] @ [W_1; ..; W_M] / M + mean b
        self.w_out = c(np.concatenate([g(m.out.weight).T * g(m.moving) for m in nets]) / M)
        self.b_out = c(np.mean([g(m.out.bias) * g(m.moving) for m in nets], axis=0))

    def one_pass(self, obs: np.ndarray) -> np.ndarray:
        """(N, D) -> (H, D): the members' mean."""
        last = obs[-1]
        M, C = self.members, self.cfg.width
        c = self.dct_obs @ obs - self.dct_ones[:, None] * last[None, :]
        z = np.ascontiguousarray((c @ self.w_in + self.b_in).reshape(len(c), M, C).transpose(1, 0, 2))  # (M, L, C)
        y = np.empty_like(z)  # the temporal products, reused by every block (this call's own: no state between calls)
        inv_c = 1.0 / C
        red, mul = np.add.reduce, np.matmul  # LayerNorm by bare sums (ndarray.mean's wrapper costs as much as the sum), in place
        for ws, gamma, beta, eps in self.blocks:
            for m in range(M):
                mul(ws[m], z[m], out=y[m])
            y -= red(y, axis=2, keepdims=True) * inv_c
            s = red(y * y, axis=2, keepdims=True)
            s += eps
            y /= np.sqrt(s, out=s)
            y *= gamma
            y += beta
            z += y
        zc = z.transpose(1, 0, 2).reshape(z.shape[1], M * C)  # (L, M * C)
        y = self.dct_tail @ (zc @ self.w_out + self.b_out)
        return y + last

    def __call__(self, observed: np.ndarray, horizon: int) -> np.ndarray:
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
