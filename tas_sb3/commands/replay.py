"""``tas-sb3 replay``: replay a PushT demonstration open-loop and show how closely it is matched."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "replay",
        help="replay a PushT demonstration open-loop in tas_sb3/PushT-v0",
        description="Reset tas_sb3/PushT-v0 to a demonstration's first recorded state, replay its "
        "actions open-loop, and print the block's distance from the recorded states at every "
        "step and the final coverage.",
    )
    parser.add_argument("episode", type=int, help="demonstration index (0–205 for PushT)")
    parser.add_argument("--zarr", type=Path, default=None,
                        help="a Diffusion-Policy replay buffer (.zarr) to read instead of the "
                        "bundled demonstrations")
    parser.add_argument("--steps", type=int, default=None,
                        help="replay at most this many actions (default: the whole episode)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from tas_sb3.data import load_pusht_demos
    from tas_sb3.envs import PushTEnv
    from tas_sb3.envs.pusht import replay_open_loop
    from tas_sb3.envs.pusht_geometry import SUCCESS_THRESHOLD, coverage

    console = Console()
    demos = load_pusht_demos(args.zarr)
    if not 0 <= args.episode < demos.n_episodes:
        console.print(f"[red]episode {args.episode} out of range: the demonstrations have "
                      f"{demos.n_episodes} episodes (0–{demos.n_episodes - 1})[/red]")
        return 2
    if args.steps is not None and args.steps < 1:
        console.print(f"[red]--steps must be at least 1, got {args.steps}[/red]")
        return 2
    ep = demos.episode(args.episode)
    actions = ep["action"] if args.steps is None else ep["action"][: args.steps]
    states, covers = replay_open_loop(PushTEnv(), ep["state"][0], actions)
    recorded = ep["state"].astype(np.float64)
    table = Table(title=f"PushT demonstration {args.episode}: open-loop replay")
    for column in ("step", "block error (px)", "angle error (rad)", "coverage", "recorded"):
        table.add_column(column, justify="right")
    worst = 0.0
    for t in range(1, min(len(states), len(recorded))):  # the last action's result is unrecorded
        err = float(np.hypot(*(states[t, 2:4] - recorded[t, 2:4])))
        turn = abs((states[t, 4] - recorded[t, 4] + np.pi) % (2 * np.pi) - np.pi)
        worst = max(worst, err)
        table.add_row(str(t), f"{err:.2e}", f"{turn:.2e}", f"{covers[t]:.4f}",
                      f"{coverage(*recorded[t, 2:]):.4f}")
    console.print(table)
    final = covers[-1]
    outcome = "success" if final > SUCCESS_THRESHOLD else "no success"
    console.print(f"{len(actions)} actions replayed; largest block error {worst:.2e} px; "
                  f"final coverage {final:.4f} ({outcome}, threshold {SUCCESS_THRESHOLD})")
    return 0
