"""``tas-sb3 collect``: scripted demonstrations for a MuJoCo assembly task (BC trainer format).

Example::

    tas-sb3 collect --env peg-insertion --episodes 50 --out demos/peg.npz

writes ``obs``, ``action`` (per step) and ``episode_ends`` (cumulative lengths); only
successful attempts are kept. ``tas-sb3 bc --env peg-insertion --data demos/peg.npz`` trains
on them (without ``--data`` it uses the 50 demonstrations shipped with the package).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("collect", help="scripted demonstrations for a MuJoCo task",
                              description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    from tas_sb3.tasks import TASKS

    collectors = [name for name in TASKS if not name.startswith("pusht-")]  # human demos
    p.add_argument("--env", required=True, choices=collectors,
                   help="an assembly task (the -noisy variants show the demonstrator noise)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="seed of the first attempt")
    p.add_argument("--out", type=Path, required=True, help=".npz file to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from tas_sb3.envs.assembly import collect_demos

    noisy = args.env.endswith("-noisy")
    data = collect_demos(args.env.removesuffix("-noisy"), args.episodes, args.seed, noisy=noisy)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **data)
    lengths = np.diff(np.concatenate([[0], data["episode_ends"]]))
    print(json.dumps({"episodes": len(lengths), "attempts": int(data["attempts"]),
                      "steps": int(data["episode_ends"][-1]),
                      "mean_length": round(float(lengths.mean()), 1), "out": str(args.out)}))
    return 0
