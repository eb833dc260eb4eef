"""``tas-sb3 analyze``: which candidate a trained selector executes when (paper Fig. 6).

Example::

    tas-sb3 analyze runs/tas/my-run --episodes 500 --seed 300000

evaluates the run's selector (argmax) on ``--episodes`` episodes through the evaluation runner,
keeps the per-step selections of the successful ones, aligns them in time by DTW on the
coverage and writes into ``--out`` (default ``RUN/analysis``): ``selection_aligned.csv``
(P_0 … P_{k-1} and P(SAME/NEWER/OLDER) per aligned step), ``selection_overall.csv``,
``selection_patterns.png`` and the evaluation itself (``episodes/``, traces included).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("analyze", help="selection patterns of a trained selector",
                              description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("run", help="tas-sb3 train run folder or shipped selector name")
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--seed", type=int, default=300_000, help="seed of episode 0")
    p.add_argument("--n-envs", type=int, default=50)
    p.add_argument("--out", type=Path, default=None, help="default: RUN/analysis")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    import torch
    from rich.console import Console
    from rich.table import Table

    from tas_sb3.evaluation import evaluate
    from tas_sb3.evaluation.patterns import PATTERNS, selection_statistics
    from tas_sb3.tas.agent import load_selector

    torch.set_num_threads(1)
    agent = load_selector(args.run)
    if agent.config.residual == "base":
        raise SystemExit(f"{args.run} trained a residual on the base alone: it selects nothing")
    out = args.out or (Path(args.run) / "analysis" if Path(args.run).is_dir()
                       else Path("runs") / "analysis" / str(args.run))
    result = evaluate(agent.executor(), agent.make_env, args.episodes, n_envs=args.n_envs,
                      base_seed=args.seed, name=agent.config.method)
    result.save(out / "episodes")
    episodes = json.loads((out / "episodes" / "episodes.json").read_text())
    stats = selection_statistics(episodes, agent.k)
    stats.save(out)

    console = Console()
    s = result.summary()
    table = Table(title=f"{args.run}: {stats.n_episodes} successful of {s['n_episodes']} "
                        f"episodes (SR {100 * s['success_rate']:.1f}%), seeds "
                        f"{args.seed}..{args.seed + args.episodes - 1}")
    table.add_column("quantity")
    table.add_column("overall probability", justify="right")
    for i, p in enumerate(stats.index_overall):
        table.add_row(f"P{i}", f"{p:.3f}")
    for (name, _), p in zip(PATTERNS, stats.pattern_overall, strict=True):
        table.add_row(name, f"{p:.3f}")
    console.print(table)
    console.print(f"figure and CSVs in {out}")
    return 0
