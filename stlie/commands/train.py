"""Train a predictor from a YAML config; rerunning the same command resumes from the last checkpoint.

Examples::

    teleop train configs/models/arm_sthrn.yaml
    torchrun --nproc_per_node 2 -m stlie.cli train configs/models/arm_sthrn.yaml   # DDP
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="training YAML: a file, or a shipped config by name (arm_dctmlp, arm_sthrn, h36m_paper, ...)")
    p.add_argument("--data", help="recorded-motion folder (default: $STLIE_DATA or ../shared/data)")
    p.add_argument("--out-dir", help="override the config's out_dir")
    p.add_argument("--steps", type=int, help="override the number of training steps")
    p.add_argument("--max-steps", type=int, help="stop after this many steps in this invocation (resume later)")
    p.add_argument("--export", help="copy the best checkpoint here when done (e.g. stlie/checkpoints/arm_sthrn.pt)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--shrinkage-only", action="store_true",
                   help="a finished run: fit the shrinkage toward holding into its best.pt again (and export), no training")
    p.add_argument("--shrinkage-into", metavar="CHECKPOINT",
                   help="fit the shrinkage toward holding into this checkpoint file, on the config's validation split; no training")


def main(args: argparse.Namespace) -> int:
    from stlie.data.paths import find_data_root
    from stlie.training.config import load_train_config
    from stlie.training.trainer import Trainer

    cfg = load_train_config(args.config)
    if args.shrinkage_into:
        from stlie.training.sequences import build
        from stlie.training.trainer import fit_shrinkage_into

        motion = build(find_data_root(args.data), cfg.data, cfg.model.window + 1 + cfg.horizon)
        fit_shrinkage_into(args.shrinkage_into, motion.val, cfg.horizon, cfg.name, motion.val_sources)
        return 0
    if args.out_dir:
        cfg.out_dir = args.out_dir
    if args.steps:
        cfg.steps = args.steps
    trainer = Trainer(cfg, find_data_root(args.data), progress=not args.no_progress)
    if trainer.dist.rank == 0:
        n = trainer.model.num_parameters()
        print(f"{cfg.name}: {len(trainer.motion.train)} training / {len(trainer.motion.val)} validation sequences, {n:,} parameters")
    if args.shrinkage_only:
        if trainer.step < cfg.steps:
            raise SystemExit(f"error: {cfg.out_dir} has trained {trainer.step} of {cfg.steps} steps; finish training first")
        trainer.fit_shrinkage()
        result = {"steps": trainer.step, "shrinkage": "refitted"}
    else:
        result = trainer.fit(args.max_steps)
    if trainer.dist.rank == 0:
        print(json.dumps(result, indent=1))
        if args.export and trainer.step >= cfg.steps:
            Path(args.export).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(Path(cfg.out_dir) / "best.pt", args.export)
            print(f"exported {Path(cfg.out_dir) / 'best.pt'} -> {args.export}")
    if trainer.dist.enabled:
        import torch.distributed as dist

        dist.destroy_process_group()
    return 0
