"""The trainer: seeded window sampling, validation, best-checkpoint selection, resume, DDP.

Resume: ``<out_dir>/last.pt`` holds model, optimiser and step, written atomically every
``checkpoint_every`` steps; starting the same config again continues from it. Batches are
a pure function of (seed, step), so a resumed run sees the same batches it would have.

Scale-out: under ``torchrun --nproc_per_node N`` every process draws the same global batch
and trains on its 1/N share with DistributedDataParallel (gloo on CPU, nccl on GPU); the
averaged gradient equals the single-process one on the whole batch.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from stlie.checkpoint import load_checkpoint, save_checkpoint
from stlie.errors import ConfigError
from stlie.models.loss import chain_dim_weights, make_loss_weights, rotation_of_dims, weighted_error, weighted_l2
from stlie.models.dctmlp import DCTMLPConfig, DCTMLPEnsemble, build_dctmlp
from stlie.models.predictor import MIN_HISTORY
from stlie.models.sthrn import STHRN, STHRNConfig
from stlie.training.config import DataConfig, ModelConfig, TrainConfig
from stlie.training.selection import WristVsHold
from stlie.training.sequences import MotionSet, build, layout_and_weights, model_norm


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    enabled: bool = False


def init_distributed() -> Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    torch.distributed.init_process_group(backend)
    return Dist(torch.distributed.get_rank(), world, True)


class WindowSampler:
    """Random windows of ``length`` frames, sequences chosen in proportion to their length.

    With ``time_scale`` f > 1 each window is read from the sequence at a random speed in
    [1/f, f] (log-uniform), linearly interpolated: the same motion, performed faster or slower.
    """

    def __init__(self, seqs: list[np.ndarray], length: int, time_scale: float = 1.0,
                 sources: list[str] | None = None, source_weights: dict[str, float] | None = None):
        need = int(math.ceil((length - 1) * time_scale)) + 1
        keep = [i for i, s in enumerate(seqs) if len(s) >= need]
        self.seqs = [seqs[i] for i in keep]
        if not self.seqs:
            raise ConfigError(f"no sequence is at least {need} frames long; shorten model.window or horizon")
        self.length, self.time_scale = length, time_scale
        room = np.array([len(s) - need + 1 for s in self.seqs], dtype=float)
        if source_weights and sources is not None:
            src = np.array([sources[i] for i in keep])
            unknown = set(source_weights) - set(src)
            if unknown:
                raise ConfigError(f"data.source_weights names {sorted(unknown)}, but the training sources are {sorted(set(src))}")
            for name in set(src):  # each source's total share, in proportion to length within it
                sel = src == name
                room[sel] *= float(source_weights.get(name, 0.0)) / room[sel].sum()
        self.p = room / room.sum()

    def batch(self, rng: np.random.Generator, n: int) -> np.ndarray:
        which = rng.choice(len(self.seqs), size=n, p=self.p)
        out = np.empty((n, self.length, self.seqs[0].shape[1]), dtype=np.float32)
        for k, i in enumerate(which):
            seq = self.seqs[i]
            if self.time_scale == 1.0:
                start = rng.integers(0, len(seq) - self.length + 1)
                out[k] = seq[start : start + self.length]
                continue
            speed = math.exp(rng.uniform(-math.log(self.time_scale), math.log(self.time_scale)))
            span = (self.length - 1) * speed
            t = rng.uniform(0, len(seq) - 1 - span) + speed * np.arange(self.length)
            lo = np.minimum(np.floor(t).astype(int), len(seq) - 2)
            a = (t - lo)[:, None]
            out[k] = (1 - a) * seq[lo] + a * seq[lo + 1]
        return out


def input_faults(obs: torch.Tensor, p: float, gen: torch.Generator | None = None) -> torch.Tensor:
    """Tracker-like faults on observed windows [B, T, D]: with probability p a run of held
    frames (the tracker repeats its last output), and with probability p a one-frame jump."""
    if p <= 0:
        return obs
    B, T, _ = obs.shape
    obs = obs.clone()
    hold = torch.rand(B, generator=gen) < p
    for b in torch.nonzero(hold).flatten().tolist():
        a = int(torch.randint(1, T - 1, (1,), generator=gen))
        n = int(torch.randint(1, 4, (1,), generator=gen))
        obs[b, a : a + n] = obs[b, a - 1 : a]
    jump = torch.rand(B, generator=gen) < p
    for b in torch.nonzero(jump).flatten().tolist():
        a = int(torch.randint(0, T - 1, (1,), generator=gen))  # never the seed frame
        obs[b, a] = obs[b, a] + 0.5 * torch.randn(obs.shape[-1], generator=gen)
    return obs


def short_history(obs: torch.Tensor, p: float, min_history: int, gen: torch.Generator | None = None) -> torch.Tensor:
    """With probability p per window [B, T, D], keep only its last n frames (n uniform in
    min_history..T-1) and edge-pad the rest with the oldest kept frame: what
    :func:`stlie.models.predictor.pad_history` feeds a model before its window has filled."""
    B, T, _ = obs.shape
    if p <= 0 or T - 1 < min_history:
        return obs
    cut = torch.rand(B, generator=gen) < p
    keep = torch.randint(min_history, T, (B,), generator=gen)
    first = torch.where(cut, T - keep, torch.zeros_like(keep))  # index of the oldest kept frame
    idx = torch.maximum(torch.arange(T)[None, :], first[:, None])
    return torch.gather(obs, 1, idx[:, :, None].expand(-1, -1, obs.shape[-1]))


def build_model(cfg: TrainConfig, input_dim: int, layout, frozen_dims: list[int]):
    """The model a training config asks for (``model.kind``)."""
    m = cfg.model
    if m.kind == "dctmlp":
        return build_dctmlp(DCTMLPConfig(input_dim=input_dim, window=m.window, horizon=m.pass_horizon or cfg.horizon, width=m.width,
                                         blocks=m.blocks, dropout=m.dropout, frozen_dims=frozen_dims, members=m.members))
    return STHRN(build_model_config(cfg, input_dim, layout))


def build_model_config(cfg: TrainConfig, input_dim: int, layout) -> STHRNConfig:
    m = cfg.model
    return STHRNConfig(
        input_dim=input_dim, layout=layout, window=m.window, hidden_per_bone=m.hidden_per_bone,
        recurrent_steps=m.recurrent_steps, per_frame_weights=m.per_frame_weights,
        share_limb_weights=m.share_limb_weights, dropout=m.dropout, normalise_gates=m.normalise_gates,
        decoder_hidden=m.decoder_hidden, decoder_init=m.decoder_init, decoder_velocity=m.decoder_velocity, residual=m.residual,
        embedding=m.embedding, temporal_state_reads=m.temporal_state_reads, init=m.init, init_std=m.init_std,
    )  # fmt: skip


#: Settings that change how fast a run goes, never what it learns: a resumed run may differ in these.
RUNTIME_KEYS = ("threads", "checkpoint_every")


def _learning_keys(config: dict) -> dict:
    return {k: v for k, v in config.items() if k not in RUNTIME_KEYS}


def fit_shrinkage_into(path: str | os.PathLike, val: list[np.ndarray], horizon: int, name: str = "",
                       sources: list[str] | None = None) -> dict | None:
    """Fit :mod:`stlie.models.shrinkage` for the model in ``path`` on raw validation sequences and store it there.

    With ``sources`` (one label per sequence) every source counts equally in the fit, each
    by its squared error relative to its own holding error (see ``shrinkage.fit``)."""
    from stlie.models.predictor import load_learned

    got = fit_shrinkage_for(load_learned(str(path), shrink=False), val, horizon, sources)
    if got is None:
        return None
    fitted, windows = got
    ck = load_checkpoint(str(path))
    ck["shrinkage"] = fitted.to_dict()
    save_checkpoint(path, ck)
    print(f"{name}: shrinkage toward holding fitted on {windows} validation windows into {path}; factors at frames 1/5/10/25 per cell "
          + "; ".join("/".join(f"{f[min(k, len(f) - 1)]:.2f}" for k in (0, 4, 9, 24)) for f in fitted.factors))
    return fitted.to_dict()


def fit_shrinkage_for(raw, val: list[np.ndarray], horizon: int, sources: list[str] | None = None):
    """(:class:`~stlie.models.shrinkage.Shrinkage`, windows fitted on) for the unshrunk predictor ``raw`` on raw
    sequences ``val`` (every window of ``raw.min_window + horizon`` frames, stride 3), or None if none is that long."""
    from stlie.evaluation.arm import windows_from
    from stlie.models import shrinkage

    length = raw.min_window + horizon
    keep = [k for k, s in enumerate(val) if len(s) >= length]
    if not keep:
        return None
    per_seq = [windows_from([val[k]], length, 3) for k in keep]
    wins = np.concatenate(per_seq)
    groups = np.concatenate([[sources[k]] * len(w) for k, w in zip(keep, per_seq)]) if sources is not None else None
    obs, truth = wins[:, : raw.min_window], wins[:, raw.min_window :]
    pred = np.concatenate([raw.predict_batch(obs[i : i + 256], horizon) for i in range(0, len(obs), 256)])
    return shrinkage.fit(obs, pred, truth, groups=groups), len(obs)


class PositionLoss:
    """Mean wrist and elbow distance (m) per window and frame, through the differentiable
    Lie -> positions map with the skeleton's standard bone lengths (what the evaluation scores)."""

    def __init__(self, fmt, norm):
        from stlie.representation import lie_to_positions_torch

        if fmt.name != "arm_lie":
            raise ConfigError("position_weight and consistency_weight need the arm format (data.kind: arm)")
        self.skeleton, self._fk = fmt.skeleton, lie_to_positions_torch
        self.mean = torch.tensor(norm.mean, dtype=torch.float32)
        self.std = torch.tensor(norm.std, dtype=torch.float32)
        arms = [j for side in fmt.skeleton.arm_joints.values() for j in side[1:]]  # elbows and wrists
        self.joints = arms
        self.wrists = [k for k, j in enumerate(arms) if j in {side[-1] for side in fmt.skeleton.arm_joints.values()}]

    def positions(self, z: torch.Tensor) -> torch.Tensor:
        raw = z * self.std + self.mean
        return self._fk(self.skeleton, raw.view(*raw.shape[:-1], -1, 3))[..., self.joints, :]

    def __call__(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return (self.positions(pred) - self.positions(target)).norm(dim=-1).mean(-1)


class Trainer:
    def __init__(self, cfg: TrainConfig, data_root: Path, motion: MotionSet | None = None, progress: bool = True):
        self.cfg = cfg
        self.dist = init_distributed()
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        length = cfg.model.window + 1 + cfg.horizon
        self.val_h = cfg.val_horizon or cfg.horizon
        val_length = cfg.model.window + 1 + self.val_h
        self.motion = motion or build(data_root, cfg.data, max(length, val_length))
        self.norm, mask = model_norm(self.motion.format, self.motion.train)
        layout, per_dim = layout_and_weights(self.motion.format, self.norm, mask)
        if cfg.loss_weights != "subtree":  # eq. 15's form (layout_and_weights gives "subtree")
            per_dim = chain_dim_weights(self.motion.format, self.norm.dims_used, cfg.loss_weights)
        self.model = build_model(cfg, self.norm.dims_used.size, layout, [int(d) for d in np.flatnonzero(mask == 0)])
        self.model_cfg = self.model.cfg
        self.weights = make_loss_weights(cfg.loss, per_dim, mask)
        # Eq. 14's norm is per rotation: which rotation each model dim belongs to.
        self.groups = torch.from_numpy(rotation_of_dims(self.motion.format, self.norm.dims_used)) if cfg.loss_error == "norm" else None
        weights = cfg.member_position_weights or [cfg.position_weight]
        arm = (PositionLoss(self.motion.format, self.norm)
               if self.motion.format.name == "arm_lie" or max(weights) > 0 or cfg.consistency_weight > 0 else None)
        self._positions = arm if cfg.position_weight > 0 else None
        self._steady = cfg.consistency_weight > 0 and arm is not None
        self._arm = arm  # validation reports the steadiness of every arm model, trained for it or not
        norm_seqs = lambda seqs: [self.norm.normalize(s).astype(np.float32) for s in seqs]  # noqa: E731
        # the steadiness term reads one frame past the window: the newest frame of the shifted window
        train = norm_seqs(self.motion.train)
        self.train_sampler = WindowSampler(train, length + self._steady, cfg.time_scale, self.motion.train_sources, cfg.data.source_weights)
        #: an ensemble whose members draw from their own mixes of sources: one sampler per member
        self.member_samplers = [WindowSampler(train, length + self._steady, cfg.time_scale, self.motion.train_sources, w)
                                for w in cfg.member_source_weights] if cfg.member_source_weights else None
        val = norm_seqs(self.motion.val)
        self.val_sampler = WindowSampler(val, val_length) if val else None
        self.val_batch = self.val_sampler.batch(np.random.default_rng(cfg.seed + 10_000), cfg.val_windows) if self.val_sampler else None
        self.selector = self._selector(val) if cfg.select_by == "wrist_vs_hold" else None
        self.horizon_w = self._horizon_weights()
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        # the weights' moving average (torch's AveragedModel): what is validated and exported when on
        self.ema = (torch.optim.swa_utils.AveragedModel(self.model, multi_avg_fn=torch.optim.swa_utils.get_ema_multi_avg_fn(cfg.ema_decay))
                    if cfg.ema_decay > 0 else None)
        self.step = 0
        self.best_val = math.inf
        self.best_score = math.inf  #: the selection score of best.pt (select_by: wrist_vs_hold)
        self.history: list[dict] = []
        self.out = Path(cfg.out_dir)
        self.progress = progress and self.dist.rank == 0
        self.init_step: int | None = None  #: the source run's step, for a warm start
        if not self._resume() and cfg.init_from:
            self._warm_start(cfg.init_from)
        self.ddp = torch.nn.parallel.DistributedDataParallel(self.model) if self.dist.enabled else self.model

    def _selector(self, val: list[np.ndarray]) -> WristVsHold:
        """The selection score over the normalised validation sequences ``val``, grouped by source."""
        if not val or self.motion.val_sources is None or self._arm is None:
            raise ConfigError("select_by: wrist_vs_hold needs arm validation recordings; use select_by: val_loss")
        by_source: dict[str, list[np.ndarray]] = {}
        for seq, source in zip(val, self.motion.val_sources):
            by_source.setdefault(source, []).append(seq)
        return WristVsHold(by_source, self.cfg.model.window + 1, self.cfg.data.rate_hz, self._arm.positions, self._arm.wrists)

    def _horizon_weights(self) -> torch.Tensor:
        h = self.cfg.horizon
        if self.cfg.horizon_weighting == "uniform":
            return torch.ones(h)
        if self.cfg.horizon_weighting != "inverse_zero_velocity":
            raise ConfigError(f"horizon_weighting must be 'uniform' or 'inverse_zero_velocity', not '{self.cfg.horizon_weighting}'")
        b = torch.from_numpy(self.train_sampler.batch(np.random.default_rng(self.cfg.seed + 20_000), 512))
        w = self.cfg.model.window + 1
        if self._positions is not None:  # relative to holding, in the space the loss is measured in
            zv = self._positions(b[:, w - 1 : w].expand(-1, h, -1), b[:, w : w + h]).mean(0)
        elif self.groups is not None:  # the norm form of eq. 14
            zv = weighted_error(b[:, w - 1 : w], b[:, w : w + h], self.weights, self.groups).mean(0)
        else:
            zv = ((b[:, w - 1 : w] - b[:, w : w + h]) ** 2 * self.weights).sum(-1).mean(0)
        inv = 1.0 / zv.clamp_min(1e-8)
        return inv / inv.mean()

    # --- checkpoints -----------------------------------------------------------------
    def _warm_start(self, source: str) -> None:
        ck = load_checkpoint(source)
        theirs_cfg = ck.get("model_config")  # through from_dict: options it predates read as their defaults
        if theirs_cfg is None or type(self.model_cfg).from_dict(theirs_cfg).to_dict() != self.model_cfg.to_dict():
            raise ConfigError(f"init_from {source}: its model config differs from this run's; warm starts need the same architecture")
        mine = self.norm.to_dict()
        theirs = ck.get("norm", {})
        if set(mine) != set(theirs) or any(not np.allclose(np.asarray(mine[k]), np.asarray(theirs[k])) for k in mine):
            raise ConfigError(f"init_from {source}: its normalisation statistics differ from this run's data; use the same data config")
        self.model.load_state_dict(ck["model_state"])
        if "optimizer" in ck:
            self.opt.load_state_dict(ck["optimizer"])
        self.init_step = int(ck.get("step", 0))
        if self.dist.rank == 0:
            print(f"{self.cfg.name}: warm start from {source} (its step {self.init_step})")

    def _resume(self) -> bool:
        last = self.out / "last.pt"
        if not last.is_file():
            return False
        state = load_checkpoint(last)  # weights_only: a last.pt from elsewhere cannot run code
        saved, now = _learning_keys(state.get("config") or {}), _learning_keys(self.cfg.to_dict())
        # A setting added to TrainConfig after the run started reads as its default there.
        defaults = {f.name: f.default for f in fields(TrainConfig) if f.default is not MISSING}
        if isinstance(saved.get("model"), dict):  # and a model option added since, likewise
            saved["model"] = {**asdict(ModelConfig()), **saved["model"]}
        if isinstance(saved.get("data"), dict):  # a data option added since, likewise
            saved["data"] = {**asdict(DataConfig()), **saved["data"]}
        changed = sorted(k for k in saved.keys() | now.keys() if saved.get(k, defaults.get(k)) != now.get(k, defaults.get(k)))
        if changed:
            raise ConfigError(f"{last} was written by a different config (differs in: {', '.join(changed)}); "
                              "use another out_dir or delete it to start over")
        self.model.load_state_dict(state.get("train_model_state", state["model_state"]))
        if self.ema is not None and "ema_state" in state:
            self.ema.load_state_dict(state["ema_state"])
        self.opt.load_state_dict(state["optimizer"])
        self.step, self.best_val, self.history = state["step"], state["best_val"], state["history"]
        self.best_score = state.get("best_score", math.inf)
        self.init_step = state.get("init_step")
        if self.dist.rank == 0:
            print(f"resuming {self.cfg.name} from step {self.step} ({last})")
        return True

    def model_payload(self) -> dict:
        return {
            "model_kind": getattr(self.model, "kind", "sthrn"),
            "model_state": self.exported.state_dict(),
            "model_config": self.model_cfg.to_dict(),
            "format": self.motion.format.describe(),
            "norm": self.norm.to_dict(),
            "rate_hz": self.cfg.data.rate_hz,
            "horizon": self.cfg.horizon,
            "max_horizon": self.cfg.max_horizon,
            "min_history": MIN_HISTORY if self.cfg.short_history > 0 else None,  # padded short histories: trained on them
            "data": self.motion.description,
            "train_config": self.cfg.to_dict(),
            "step": self.step,
            "best_val": self.best_val,
            "best_score": self.best_score,
            "select_by": self.cfg.select_by,
            "validation": self.history[-1] if self.history and self.history[-1]["step"] == self.step else None,  # this step's check
            "init_step": self.init_step,
        }

    def _save(self, best: bool, best_loss: bool = False) -> None:
        if self.dist.rank != 0:
            return
        payload = self.model_payload()
        if best:
            save_checkpoint(self.out / "best.pt", payload)
        if best_loss and self.selector is not None:  # what val_loss would have picked, to compare
            save_checkpoint(self.out / "best_val_loss.pt", payload)
        last = {**payload, "optimizer": self.opt.state_dict(), "config": self.cfg.to_dict(), "history": self.history}
        if self.ema is not None:  # the raw weights the optimiser steps, and the average's own state, to resume both
            last.update(train_model_state=self.model.state_dict(), ema_state=self.ema.state_dict())
        save_checkpoint(self.out / "last.pt", last)

    def fit_shrinkage(self, checkpoint: str | os.PathLike | None = None) -> dict | None:
        """Fit the calibrated shrinkage toward holding on the validation windows into ``checkpoint`` (default: this run's best.pt)."""
        path = Path(checkpoint) if checkpoint is not None else self.out / "best.pt"
        if not path.is_file():
            return None
        return fit_shrinkage_into(path, self.motion.val, self.cfg.horizon, self.cfg.name, self.motion.val_sources)

    @property
    def exported(self) -> torch.nn.Module:
        """The weights validated and exported: the moving average when ``ema_decay`` is on, else the trained ones."""
        return self.ema.module if self.ema is not None else self.model

    # --- loop ---------------------------------------------------------------------------
    def _lr(self) -> float:
        frac = self.step / max(1, self.cfg.steps)
        return self.cfg.lr * (self.cfg.lr_decay + (1 - self.cfg.lr_decay) * 0.5 * (1 + math.cos(math.pi * frac)))

    def _loss(self, batch: torch.Tensor, model, train: bool = False, frame_weights: torch.Tensor | None = None) -> torch.Tensor:
        n = self.cfg.model.window + 1
        steady = train and self._steady
        obs = batch[:, : n + steady]  # with the steadiness term, one frame more: the shifted window's newest
        if train and self.cfg.input_noise > 0:  # tracker-like jitter on what the model sees, never on the targets
            obs = obs + self.cfg.input_noise * torch.randn_like(obs) * (self.weights > 0)
        if train:
            obs = input_faults(obs, self.cfg.input_dropout)
            obs = short_history(obs, self.cfg.short_history, MIN_HISTORY)
        w = self.horizon_w if frame_weights is None else frame_weights
        target = batch[:, n : n + len(w)]
        # an ensemble trains each member on its own loss and its own share of the batch (independent runs in one);
        # validation scores their mean forecast
        if train and isinstance(self.model, DCTMLPEnsemble):
            preds = model(obs[:, :n], len(w), split=True)
            targets = target.reshape(len(preds), -1, *target.shape[1:])
            pw = self.cfg.member_position_weights or [self.cfg.position_weight] * len(preds)  # validation: position_weight
            return sum(self._accuracy(p, t, w, k) for p, t, k in zip(preds, targets, pw)) / len(preds)
        pred = model(obs[:, :n], len(w))
        loss = self._accuracy(pred, target, w)
        if steady:
            loss = loss + self.cfg.consistency_weight * self._steadiness(model, obs, pred, w)
        return loss

    def _accuracy(self, pred: torch.Tensor, target: torch.Tensor, w: torch.Tensor, position_weight: float | None = None) -> torch.Tensor:
        loss = weighted_l2(pred, target, self.weights, w, self.groups)
        pw = self.cfg.position_weight if position_weight is None else position_weight
        if pw > 0:
            loss = loss + pw * (self._arm(pred, target) * w).mean()
        return loss

    def _steadiness(self, model, obs: torch.Tensor, pred: torch.Tensor, w: torch.Tensor,
                    shift: torch.Tensor | None = None) -> torch.Tensor:
        """How far the forecast moves when its window moves later by ``shift`` frames (random in [0, 1) per window):
        obs [B, N + 1, D] (the window and the next frame), pred [B, H, D] the forecast from obs[:, :N]; the
        shifted forecast against pred interpolated at the same instants, horizon-weighted mean distance (m)."""
        a = torch.rand(len(obs), 1, 1) if shift is None else shift
        moved = model((1 - a) * obs[:, :-1] + a * obs[:, 1:], pred.shape[1] - 1)
        same_instants = (1 - a) * pred[:, :-1] + a * pred[:, 1:]
        return (self._arm(moved, same_instants) * w[: pred.shape[1] - 1]).mean()

    def _train_batch(self, at: int) -> torch.Tensor:
        """This process's share of step ``at``'s batch: a pure function of (seed, step); an ensemble's members in blocks."""
        rng = np.random.default_rng([self.cfg.seed, at])
        if self.member_samplers is None:
            return torch.from_numpy(self.train_sampler.batch(rng, self.cfg.batch_size * self.cfg.model.members)[self.dist.rank :: self.dist.world])
        # each member's block from its own sampler, each block shared out between the processes
        blocks = [s.batch(rng, self.cfg.batch_size) for s in self.member_samplers]
        return torch.from_numpy(np.concatenate([b[self.dist.rank :: self.dist.world] for b in blocks]))

    def train_step(self) -> float:
        at = self.step + (self.init_step or 0)  # a warm start carries on with the source run's batch sequence
        mine = self._train_batch(at)
        total = self.cfg.batch_size * self.cfg.model.members  # an ensemble: a batch per member
        for g in self.opt.param_groups:
            g["lr"] = self._lr()
        self.model.train()
        torch.manual_seed(self.cfg.seed * 1_000_003 + at)  # dropout masks are a function of the step too
        loss = self._loss(mine, self.ddp, train=True) * (len(mine) * self.dist.world / total)
        self.opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.opt.step()
        if self.ema is not None:
            self.ema.update_parameters(self.model)
        self.step += 1
        return float(loss.detach())

    @torch.no_grad()
    def validate(self) -> float:
        if self.val_batch is None:
            return math.nan
        model = self.exported
        model.eval()
        frames = None if self.cfg.val_horizon is None else torch.ones(self.val_h)
        losses = [float(self._loss(torch.from_numpy(self.val_batch[i : i + 64]), model, frame_weights=frames))
                  for i in range(0, len(self.val_batch), 64)]
        return float(np.mean(losses))

    @torch.no_grad()
    def val_steadiness(self) -> float:
        """The steadiness term (m) on the validation windows shifted by half a frame, horizon-weighted as in training."""
        if self.val_batch is None or self._arm is None:
            return math.nan
        model, n, w = self.exported, self.cfg.model.window + 1, self.horizon_w
        model.eval()
        out = []
        for i in range(0, len(self.val_batch), 64):
            obs = torch.from_numpy(self.val_batch[i : i + 64, : n + 1])
            out.append(float(self._steadiness(model, obs, model(obs[:, :n], len(w)), w, torch.full((len(obs), 1, 1), 0.5))))
        return float(np.mean(out))

    def fit(self, max_steps: int | None = None) -> dict:
        cfg = self.cfg
        stop = min(cfg.steps, self.step + max_steps) if max_steps else cfg.steps
        bar = tqdm(total=cfg.steps, initial=self.step, desc=cfg.name, disable=not self.progress, dynamic_ncols=True)
        t0, n0 = time.perf_counter(), self.step
        loss = math.nan
        while self.step < stop:
            loss = self.train_step()
            rate = (self.step - n0) * cfg.batch_size / max(1e-9, time.perf_counter() - t0)
            bar.update(1)
            best = {"best_val": f"{self.best_val:.4f}"} if self.selector is None else {"best_score": f"{self.best_score:.4f}"}
            bar.set_postfix(loss=f"{loss:.4f}", windows_per_s=f"{rate:.0f}", **best)
            end = self.step == stop
            if self.step % cfg.val_every == 0 or end:
                val = self.validate()
                lower_loss = val < self.best_val or (math.isnan(val) and end)
                if lower_loss and not math.isnan(val):
                    self.best_val = val
                entry = {"step": self.step, "train_loss": loss, "val_loss": val, "lr": self._lr(), "val_steadiness_m": self.val_steadiness()}
                improved = lower_loss
                if self.selector is not None:
                    self.exported.eval()
                    score, per_source = self.selector(self.exported)
                    entry.update(val_score=score, val_score_by_source=per_source)
                    improved = score < self.best_score
                    self.best_score = min(score, self.best_score)
                self.history.append(entry)
                self._save(best=improved, best_loss=lower_loss)
                if not self.progress and self.dist.rank == 0:  # a log line instead of the bar
                    steady = self.history[-1]["val_steadiness_m"]
                    print(f"step {self.step}/{cfg.steps} loss {loss:.4f} val {val:.4f} best {self.best_val:.4f} "
                          + (f"score {entry['val_score']:.4f} best {self.best_score:.4f} " if self.selector is not None else "")
                          + (f"steadiness {steady * 1000:.2f} mm " if math.isfinite(steady) else "")
                          + f"{rate:.0f} windows/s", flush=True)
            elif self.step % cfg.checkpoint_every == 0:
                self._save(best=False)
        bar.close()
        if self.step >= cfg.steps and cfg.fit_shrinkage and self.dist.rank == 0 and self.motion.val and self.motion.format.name == "arm_lie":
            self.fit_shrinkage()
        elapsed = time.perf_counter() - t0
        return {"steps": self.step, "train_loss": loss, "best_val": self.best_val, "best_score": self.best_score, "seconds": elapsed,
                "windows_per_s": (self.step - n0) * cfg.batch_size / max(elapsed, 1e-9)}
