"""Motion sequences for training and validation, per data kind, at the model rate.

* ``arm``: CMU mocap (forward kinematics -> arm keypoints) and the assembly recordings
  (cleaned keypoints), all converted to the ``arm_lie`` format. CMU validation takes are
  the highest-numbered take of each action; assembly validation is one whole task.
* ``h36m``: Human3.6M expmap at 25 fps; training subjects S1, S6, S7, S8, S9, validation
  S11. S5 (the test windows) is never touched here.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stlie import lie
from stlie.data import assembly, cmu, h36m
from stlie.data.normalization import NormStats, compute_stats
from stlie.features import ARM_LIE, H36M_EXPMAP, MotionFormat, keypoints_to_arm_lie
from stlie.models.loss import bone_weights, joint_weights
from stlie.models.sthrn import ChainLayout
from stlie.skeleton import CMU, arm_keypoints_from_body, forward_kinematics, to_z_up
from stlie.training.config import DataConfig

#: Arm takes whose bone vectors move less than this (rad, std over time) carry no arm motion.
STATIC_ARM_STD = 0.02
#: A bone vector changing by more than this between two model frames (0.6 rad in 40 ms, i.e.
#: 15 rad/s) is a recording artefact, not motion: CMU takes open with one calibration T-pose
#: frame, and mocap and OpenPose have occasional glitches. Sequences are split there.
MAX_FRAME_STEP = 0.6


@dataclass
class MotionSet:
    format: MotionFormat
    train: list[np.ndarray]  #: raw (N_i, D) frames
    val: list[np.ndarray]
    description: dict = field(default_factory=dict)  #: what went in, for the checkpoint and the logs
    train_sources: list[str] | None = None  #: source of each training sequence ("cmu", "assembly", "generated")
    val_sources: list[str] | None = None  #: the same for each validation sequence


def _resample_positions(kp: np.ndarray, src_hz: float, dst_hz: float) -> np.ndarray:
    t_src = np.arange(len(kp)) / src_hz
    t_dst = np.arange(0.0, t_src[-1] + 1e-9, 1.0 / dst_hz)
    flat = kp.reshape(len(kp), -1)
    out = np.stack([np.interp(t_dst, t_src, flat[:, k]) for k in range(flat.shape[1])], axis=1)
    return out.reshape((len(t_dst),) + kp.shape[1:])


def split_at_jumps(feats: np.ndarray, max_step: float = MAX_FRAME_STEP) -> list[np.ndarray]:
    """Split a (N, D) sequence wherever any dim jumps by more than ``max_step`` between frames."""
    if len(feats) < 2:
        return [feats]
    bad = np.flatnonzero(np.abs(np.diff(feats, axis=0)).max(axis=1) > max_step) + 1
    return [p for p in np.split(feats, bad) if len(p)]


def _finite_runs(kp: np.ndarray, min_len: int = 2) -> list[np.ndarray]:
    ok = np.all(np.isfinite(kp.reshape(len(kp), -1)), axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    return [kp[a:b] for a, b in zip(edges[::2], edges[1::2]) if b - a >= min_len]


def mirror_keypoints(kp: np.ndarray) -> np.ndarray:
    """Left/right mirror image of z-up arm keypoints (..., 6, 3): reflect y and swap sides."""
    m = kp[..., [3, 4, 5, 0, 1, 2], :].copy()
    m[..., 1] *= -1
    return m


def turn_arms(kp: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """Arm keypoints (..., 6, 3) with each arm's elbow and wrist turned about its shoulder by rotations (2, 3, 3), left then right."""
    out = kp.copy()
    for side, rot in zip((0, 3), rotations):
        shoulder = kp[..., side : side + 1, :]
        out[..., side + 1 : side + 3, :] = shoulder + (kp[..., side + 1 : side + 3, :] - shoulder) @ rot.T
    return out


def posture_copies(items: list[tuple[str, np.ndarray]], copies: int, max_deg: float, seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """``copies`` turned copies of each (name, keypoints) item: random axis, angle uniform in [0, max_deg], per arm."""
    rng = np.random.default_rng(seed)
    out = []
    for name, kp in items:
        for c in range(copies):
            axes = rng.normal(size=(2, 3))
            axes /= np.linalg.norm(axes, axis=1, keepdims=True)
            angles = np.radians(rng.uniform(0.0, max_deg, size=(2, 1)))
            out.append((f"{name}/posture{c}", turn_arms(kp, lie.exp(axes * angles))))
    return out


def _cmu_arm(root: Path, cfg: DataConfig) -> tuple[list, list, dict]:
    train_keys, val_keys = cmu.train_val_split(root)
    out: dict[str, list] = {"train": [], "val": []}
    used, skipped = [], []
    for split, keys in (("train", train_keys), ("val", val_keys)):
        for key in keys:
            action = key[0]
            if action not in cfg.cmu_actions:
                continue
            seq = cmu.resample(cmu.load_sequence(root, *key), 120.0, cfg.rate_hz)
            pos, _ = forward_kinematics(CMU, seq)
            kp = arm_keypoints_from_body(CMU, pos)
            feats, _, _ = keypoints_to_arm_lie(kp)
            name = f"cmu/{action}_{key[1]}"
            if feats[:, 6:].std(axis=0).max() < STATIC_ARM_STD:
                skipped.append(name)
                continue
            out[split].append((name, kp))
            used.append(f"{name} ({split}, {len(kp)} frames)")
    return out["train"], out["val"], {"cmu_used": used, "cmu_skipped_static_arms": skipped}


def _assembly_arm(root: Path, cfg: DataConfig) -> tuple[list, list, dict]:
    train, val, notes = [], [], []
    for task, human, trial in assembly.list_recordings(root):
        segments, report = assembly.load_clean(root, task, human, trial)
        notes.append(str(report).splitlines()[0])
        for i, seg in enumerate(segments):
            for k, run in enumerate(_finite_runs(seg.keypoints)):
                kp = _resample_positions(to_z_up(run, assembly.UP_AXIS_CAMERA), cfg.assembly_rate_hz, cfg.rate_hz)
                item = (f"assembly/T{task}H{human}t{trial}s{i}.{k}", kp)
                (val if task == cfg.assembly_val_task else train).append(item)
    return train, val, {"assembly": notes, "assembly_rate_hz": cfg.assembly_rate_hz}


def _generated_arm(cfg: DataConfig) -> tuple[list, list]:
    from stlie.data.generated_motion import generate

    def take(seed: int, minutes: float):
        m = generate(60.0 * minutes, rate_hz=50.0, seed=seed)
        return (f"generated/seed{seed}", _resample_positions(m.keypoints[:, :6], 50.0, cfg.rate_hz))

    n = max(1, int(np.ceil(cfg.generated_minutes)))
    train = [take(seed, cfg.generated_minutes / n) for seed in range(1, n + 1)]
    return train, [take(1000, 1.0)]


def build_arm(root: Path, cfg: DataConfig, min_frames: int) -> MotionSet:
    train, val, desc = _cmu_arm(root, cfg)
    if cfg.assembly:
        a_train, a_val, a_desc = _assembly_arm(root, cfg)
        train, val = train + a_train, val + a_val
        desc.update(a_desc)
    if cfg.posture_copies > 0:  # recorded takes only: generated motion has postures enough
        train = train + posture_copies(train, cfg.posture_copies, cfg.posture_deg)
        desc["posture_copies"] = f"{cfg.posture_copies} per recorded take, each arm turned up to {cfg.posture_deg:g} deg about its shoulder"
    if cfg.generated_minutes > 0:
        g_train, g_val = _generated_arm(cfg)
        train, val = train + g_train, val + g_val
        desc["generated"] = f"{cfg.generated_minutes:g} min of stlie.data.generated_motion (seeds 1..), 1 min validation (seed 1000)"
    if cfg.mirror:
        train = train + [(n + "/mirror", mirror_keypoints(kp)) for n, kp in train]
    cuts = {"train": 0, "val": 0}

    def to_feats(items, split):
        out, sources = [], []
        for name, kp in items:
            if len(kp) < 2:
                continue
            feats = keypoints_to_arm_lie(kp)[0]
            pieces = [p for p in split_at_jumps(feats) if len(p) >= min_frames]
            cuts[split] += len(pieces) - 1
            out += pieces
            sources += [name.split("/")[0]] * len(pieces)
        return out, sources

    (train_f, train_src), (val_f, val_src) = to_feats(train, "train"), to_feats(val, "val")
    desc["split_at_jumps"] = {**cuts, "max_step_rad": MAX_FRAME_STEP}
    desc.update({"kind": "arm", "rate_hz": cfg.rate_hz, "licences": "CMU mocap (free for research and products, not resold as data); assembly data MIT"})
    return MotionSet(ARM_LIE, train_f, val_f, desc, train_src, val_src)


def _validation_parts(root: Path, cfg: DataConfig) -> dict[str, list[tuple[str, np.ndarray]]]:
    parts = {"cmu": _cmu_arm(root, cfg)[1]}
    if cfg.assembly:
        parts["assembly"] = _assembly_arm(root, cfg)[1]
    if cfg.generated_minutes > 0:
        parts["generated"] = _generated_arm(cfg)[1]
    return parts


def _pieces(kp: np.ndarray, min_frames: int) -> list[np.ndarray]:
    return [p for p in split_at_jumps(keypoints_to_arm_lie(kp)[0]) if len(p) >= min_frames]


def validation_by_source(root: Path, cfg: DataConfig, min_frames: int) -> dict[str, list[np.ndarray]]:
    """The arm validation split per source (cmu, assembly, generated), cleaned as in training."""
    return {name: [p for _, kp in items for p in _pieces(kp, min_frames)] for name, items in _validation_parts(root, cfg).items()}


def validation_takes(root: Path, cfg: DataConfig, min_frames: int) -> dict[str, list[tuple[str, list[np.ndarray]]]]:
    """The validation split grouped by recording, to hold takes out from each other: source -> [(take, pieces)].

    A CMU take or an assembly recording (all its segments) is one take (``teleop eval --cross-fit``).
    """
    out: dict[str, list[tuple[str, list[np.ndarray]]]] = {}
    for source, items in _validation_parts(root, cfg).items():
        takes: dict[str, list[np.ndarray]] = {}
        for name, kp in items:
            take = re.sub(r"s\d+\.\d+$", "", name)  # assembly/T4H1t1s0.2 -> assembly/T4H1t1: a recording's segments together
            takes.setdefault(take, []).extend(_pieces(kp, min_frames))
        out[source] = [(t, pieces) for t, pieces in takes.items() if pieces]
    return out


def build_h36m(root: Path, cfg: DataConfig, min_frames: int) -> MotionSet:
    if any(s.upper() == "S5" for s in cfg.h36m_train + cfg.h36m_val):
        raise ValueError("S5 holds the Human3.6M test windows; it cannot be used for training or validation")
    train = h36m.load_split(root, cfg.h36m_train)
    val = h36m.load_split(root, cfg.h36m_val)
    desc = {"kind": "h36m", "rate_hz": 25.0, "train": sorted(f"S{s}/{a}_{k}" for s, a, k in train), "val_subjects": cfg.h36m_val,
            "licence": "Human3.6M: academic benchmarking only, never shipped"}
    keep = lambda d: [v for v in d.values() if len(v) >= min_frames]  # noqa: E731
    return MotionSet(H36M_EXPMAP, keep(train), keep(val), desc)


def build(root: Path, cfg: DataConfig, min_frames: int) -> MotionSet:
    return build_arm(root, cfg, min_frames) if cfg.kind == "arm" else build_h36m(root, cfg, min_frames)


def model_norm(fmt: MotionFormat, train: list[np.ndarray]) -> tuple[NormStats, np.ndarray]:
    """Normalisation for the model input and the loss mask over the model's dims.

    Human3.6M keeps the paper's 54 moving dims, z-scored per dim. The arm format keeps every
    dim so each bone stays a triplet for the encoder (a minimal rotation from x has no x
    component, so a third of the dims are constant; they are masked out of the loss), and
    scales all dims by one shared factor: per-dim z-scores would blow up the nearly still
    clavicles (std ~0.02 rad) and make the loss chase their wiggles instead of the arms.
    With one scale the bone-length weighted loss stays a physical quantity (length x angle).
    """
    stats = compute_stats(train)
    if fmt.name == "h36m_expmap":
        return stats, np.ones(stats.dims_used.size)
    mask = np.zeros(stats.dim)
    mask[stats.dims_used] = 1.0
    scale = float(np.sqrt(np.mean(stats.std[stats.dims_used] ** 2)))
    full = NormStats(stats.mean, np.full(stats.dim, scale), np.arange(stats.dim), np.array([], dtype=np.int64), stats.threshold)
    return full, mask


def layout_and_weights(fmt: MotionFormat, norm: NormStats, mask: np.ndarray | None = None) -> tuple[ChainLayout, np.ndarray]:
    """Chains over the model's input dims, and per-dim bone-length weights (eqs. 14-15).

    Dims with ``mask == 0`` (constant in training) belong to no chain, so the decoder never
    moves them: unsupervised outputs must not drift (a non-zero x component of a minimal
    rotation would twist the bone frame and move everything below it).
    """
    skel = fmt.skeleton
    used = list(norm.dims_used)
    if fmt.name == "arm_lie":
        chains, start = {}, 0
        for name, joints in skel.chains.items():
            dims = range(start, start + 3 * len(joints))
            chains[name] = [d for d in dims if mask is None or mask[d] > 0]
            start += 3 * len(joints)
        return ChainLayout(chains, "torso"), np.repeat(bone_weights(skel), 3)
    # Human3.6M: chains by joint over the kept dims; root position and rotation go with the spine.
    jw = joint_weights(skel)
    chain_of_joint = {j: n for n, js in skel.chains.items() for j in js}
    # Coincident or always-zero joints in the paper's grouping: spine 11-15, arms from 16/24.
    chain_of_joint.update({0: "spine", 11: "spine"})
    chains: dict[str, list[int]] = {n: [] for n in skel.chains}
    weights = []
    for k, d in enumerate(used):
        joint = -1 if d < 3 else (d - 3) // 3
        chains["spine" if joint <= 0 else chain_of_joint[joint]].append(k)
        weights.append(0.0 if joint < 0 else jw[joint])  # root translation: predicted, not supervised
    return ChainLayout(chains, "spine"), np.array(weights)
