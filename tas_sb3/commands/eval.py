"""``tas-sb3 eval``: run a chunking policy with one or more executors and report the metrics.

Example::

    tas-sb3 eval --policy pusht-keypoints-mlp --executor open-loop closed-loop \\
        --episodes 500 --out runs/eval/mlp

prints a table (success rate with its 95% Wilson interval, mean max coverage, speed,
acceleration, length) and writes ``summary.json``/``summary.csv`` plus a per-episode log
(``<executor>/episodes.json`` and ``.csv``) into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

EXECUTOR_NAMES = ("open-loop", "closed-loop")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("eval", help="evaluate a chunking policy with executors",
                              description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--policy", required=True, help="shipped checkpoint name or checkpoint folder")
    p.add_argument("--env", default=None,
                   help="task (default: the one recorded in the checkpoint), e.g. pusht-keypoints")
    p.add_argument("--executor", nargs="+", default=["open-loop"], choices=EXECUTOR_NAMES)
    p.add_argument("--n-action-steps", type=int, default=8, help="open-loop: actions per chunk")
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--n-envs", type=int, default=50, help="envs stepped together")
    p.add_argument("--seed", type=int, default=100_000, help="seed of episode 0")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--out", type=Path, default=None, help="folder for JSON/CSV results")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch
    from rich.console import Console
    from rich.table import Table

    from tas_sb3.chunking import load_chunking_policy
    from tas_sb3.evaluation import evaluate
    from tas_sb3.executors import ClosedLoopExecutor, OpenLoopExecutor
    from tas_sb3.tasks import get_task

    torch.set_num_threads(args.threads)
    policy = load_chunking_policy(args.policy)
    task_name = args.env or getattr(policy, "metadata", {}).get("task")
    if task_name is None:
        raise SystemExit("the checkpoint records no task: pass --env")
    task = get_task(task_name)
    console = Console()
    summaries = []
    for name in args.executor:
        executor = (OpenLoopExecutor(policy, args.n_action_steps) if name == "open-loop"
                    else ClosedLoopExecutor(policy))
        result = evaluate(executor, task.make_env, args.episodes, n_envs=args.n_envs,
                          base_seed=args.seed)
        summaries.append(result.summary())
        if args.out is not None:
            result.save(args.out / name)

    table = Table(title=f"{args.policy} on {task.name} ({args.episodes} episodes)")
    for column in ("executor", "SR", "95% CI", "max coverage", "speed", "accel", "length"):
        table.add_column(column, justify="left" if column == "executor" else "right")
    for s in summaries:
        table.add_row(s["name"], f"{100 * s['success_rate']:.1f}%",
                      f"[{100 * s['success_ci_low']:.1f}, {100 * s['success_ci_high']:.1f}]",
                      f"{s['mean_max_coverage']:.3f}", f"{s['mean_speed']:.2f}",
                      f"{s['mean_acceleration']:.2f}", f"{s['mean_length']:.1f}")
    console.print(table)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "summary.json").write_text(json.dumps(summaries, indent=2) + "\n")
        with (args.out / "summary.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(summaries[0]))
            writer.writeheader()
            writer.writerows(summaries)
        console.print(f"results in {args.out}")
    return 0
