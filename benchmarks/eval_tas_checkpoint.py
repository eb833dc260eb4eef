"""Evaluate one checkpoint of a ``tas-sb3 train`` run on held-out seeds, as a new run folder.

A run's periodic evaluations use the seeds of its final evaluation, so choosing a checkpoint by
them and reporting it on the same seeds would be biased. This copies the run's config and the
chosen checkpoint (as ``model.zip``) into ``--out`` and evaluates base (Vanilla-O) and TAS there
on episodes seeded ``--seed``, ``--seed + 1``, ... through the one evaluation runner
(``tas_sb3.tas.train.final_evaluation``); ``tas_sb3.tas.agent.ship_selector`` can ship the result.

    python benchmarks/eval_tas_checkpoint.py runs/tas/RUN step_3001856 --out runs/tas/RUN-3m \
        --seed 300000 --episodes 500
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
from pathlib import Path

import torch
from rich.console import Console
from stable_baselines3 import PPO

from tas_sb3.tas.train import TASTrainConfig, final_evaluation, load_base


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a tas-sb3 train run folder")
    parser.add_argument("checkpoint", help="checkpoint name in RUN/checkpoints (without .zip)")
    parser.add_argument("--out", type=Path, required=True, help="new run folder to write")
    parser.add_argument("--seed", type=int, default=300_000, help="seed of the first episode")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (a diffusion base is compute-bound: use the cores)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    source = TASTrainConfig.load(args.run)
    config = dataclasses.replace(source, log_folder=str(args.out.parent), name=args.out.name,
                                 eval_seed=args.seed, final_eval_episodes=args.episodes)
    config.run_dir.mkdir(parents=True, exist_ok=True)
    shutil.copy(args.run / "checkpoints" / f"{args.checkpoint}.zip", config.run_dir / "model.zip")
    shutil.copy(args.run / "learning_curve.csv", config.run_dir / "learning_curve.csv")
    (config.run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    trained = (args.run / "command.txt").read_text() if (args.run / "command.txt").exists() \
        else ""
    (config.run_dir / "command.txt").write_text(
        f"{trained}# checkpoint {args.checkpoint} of {args.run}, evaluated by:\n"
        f"python benchmarks/eval_tas_checkpoint.py {' '.join(argv or sys.argv[1:])}\n")
    model = PPO.load(config.run_dir / "model.zip", device="cpu")
    final_evaluation(model, load_base(config.base), config, Console())


if __name__ == "__main__":
    main()
