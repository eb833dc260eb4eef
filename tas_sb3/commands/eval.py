"""``tas-sb3 eval``: run one base with any set of executors and print one table.

Example::

    tas-sb3 eval --policy pusht-keypoints-cvae \\
        --executors open-loop closed-loop ema bid-o bid-c tas \\
        --selector runs/tas/my-cvae-run --episodes 500 --out runs/eval/cvae

Executors: ``open-loop`` (Vanilla-O, ``--n-action-steps`` per chunk), ``closed-loop``
(Vanilla-C), ``ema`` (ACT's temporal ensemble), ``bid-o`` / ``bid-c`` (Bidirectional
Decoding; the weak policy defaults to the checkpoint's recorded early one), ``tas`` (a trained
selector's argmax, ``--selector``: shipped name or ``tas-sb3 train`` run folder) and
``tas-sample`` (the same selector sampling its choice, as during training). Every executor plays
the same episodes (seeds ``--seed`` …) through the one evaluation runner.

Prints the paper's layout (SR with its 95% Wilson interval, MS = mean max coverage, speed,
acceleration) and, with ``--out``, writes ``summary.md``, ``summary.json``, ``summary.csv`` and a
per-episode log per executor (``<executor>/episodes.json``, ``.csv``).

``--resume`` extends the evaluation in ``--out`` to ``--episodes``: each executor keeps the
episodes it already played there and plays only the next seeds, so a long evaluation (BID-C
over images takes about 30 min per 100 episodes on two cores) can run in parts::

    tas-sb3 eval --policy pusht-image-diffusion --env pusht-image --executors bid-c \\
        --episodes 100 --seed 300000 --out runs/eval/bidc
    tas-sb3 eval ... --episodes 300 --out runs/eval/bidc --resume    # seeds 300100..300299

The settings must be those of the folder's last command (``--episodes``, ``--n-envs``,
``--threads`` and the executors aside).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from tas_sb3.commands import command_line

EXECUTOR_NAMES = ("open-loop", "closed-loop", "ema", "bid-o", "bid-c", "tas", "tas-sample")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("eval", help="evaluate a base policy with executors",
                              description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--policy", default=None,
                   help="shipped checkpoint name or folder (default: the selector's base)")
    p.add_argument("--env", default=None,
                   help="task (default: the one recorded in the checkpoint), e.g. pusht-keypoints")
    p.add_argument("--executors", "--executor", nargs="+", default=["open-loop"],
                   choices=EXECUTOR_NAMES, dest="executors")
    p.add_argument("--n-action-steps", type=int, default=8,
                   help="open-loop and BID-O: actions per chunk")
    p.add_argument("--weak-policy", default=None,
                   help="BID's weak policy (default: the checkpoint's recorded early one)")
    p.add_argument("--bid-samples", type=int, default=20, help="BID: samples per policy")
    p.add_argument("--ema-m", type=float, default=0.01, help="EMA: ensemble coefficient m")
    p.add_argument("--ema-replan-every", type=int, default=1,
                   help="EMA: steps between predictions (1: every step, as ACT)")
    p.add_argument("--ema-window", type=int, default=None,
                   help="EMA: average only the chunks of the last N steps (default: all l, as "
                        "ACT; N = k averages the candidates TAS selects among)")
    p.add_argument("--selector", default=None,
                   help="tas, tas-sample: shipped selector or run folder")
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--n-envs", type=int, default=50, help="envs stepped together")
    p.add_argument("--seed", type=int, default=100_000, help="seed of episode 0")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--out", type=Path, default=None, help="folder for the results")
    p.add_argument("--resume", action="store_true",
                   help="extend the evaluation in --out to --episodes (its seeds kept)")
    p.set_defaults(func=run)


# Flags a resumed evaluation may change: how many episodes, how they are batched, which
# executors run (each keeps its own episodes).
_RESUMABLE = {"episodes", "n_envs", "threads", "executors", "resume", "out", "command", "func"}


def check_resumable(args: argparse.Namespace) -> None:
    """``--resume``: refuse an ``--out`` whose last command evaluated other settings."""
    import shlex

    from tas_sb3.cli import build_parser

    if args.out is None:
        raise SystemExit("--resume extends the evaluation in --out: pass --out")
    record = args.out / "command.txt"
    if not record.is_file():
        raise SystemExit(f"--resume: {record} does not exist (nothing to extend)")
    last = record.read_text().strip().splitlines()[-1]
    before = vars(build_parser().parse_args(shlex.split(last)[1:]))
    changed = [f"--{key.replace('_', '-')} {before.get(key)!r} -> {value!r}"
               for key, value in vars(args).items()
               if key not in _RESUMABLE and before.get(key) != value]
    if changed:
        raise SystemExit(f"--resume: {args.out} was evaluated with other settings ("
                         + "; ".join(changed) + "); resume with the same ones, or use a new "
                         "--out")


def played_before(folder: Path, args: argparse.Namespace) -> Any:
    """``--resume``: the episodes already played in an executor's ``folder`` (an ``EvalResult``), or
    ``None``; refuses a log that does not start at ``--seed`` or holds more than
    ``--episodes``."""
    from tas_sb3.evaluation import EvalResult

    if not (folder / "episodes.json").is_file():
        return None
    before = EvalResult.load(folder)
    seeds = [e.seed for e in before.episodes]
    if before.base_seed != args.seed or seeds != list(range(args.seed, args.seed + len(seeds))):
        raise SystemExit(f"--resume: {folder} holds seeds {seeds[0]}..{seeds[-1]} from "
                         f"{before.base_seed}, not consecutive seeds from --seed {args.seed}")
    if before.n_episodes > args.episodes:
        raise SystemExit(f"--resume: {folder} already holds {before.n_episodes} episodes, "
                         f"more than --episodes {args.episodes}")
    return before


def check_same_action_units(trained_on: Any, base: Any, trained_spec: str, spec: str) -> None:
    """A selector reads candidates in the action units of the base it was trained on; refuse
    a base that normalizes actions differently (the selector would see other numbers)."""
    def bounds(policy: Any) -> tuple[Any, Any] | None:
        norm = getattr(policy, "action_normalizer", None)
        return None if norm is None else (norm.low, norm.high)

    if base.action_dim != trained_on.action_dim:
        raise SystemExit(f"the selector was trained on {trained_on.action_dim}-D actions of "
                         f"{trained_spec}; {spec} has {base.action_dim}-D actions")
    a, b = bounds(trained_on), bounds(base)
    same = (a is None) == (b is None) and (a is None or all(
        np.array_equal(x, y) for x, y in zip(a, b, strict=True)))
    if not same:
        raise SystemExit(f"the selector was trained on candidates of {trained_spec}; {spec} "
                         "normalizes its actions differently, so the selector would read other "
                         "units (give a base with the same action normalizer)")


def weak_policy_spec(policy_spec: str, policy: Any) -> str | None:
    """BID's default weak policy: the shipped checkpoint's recorded ``weak`` one, or the
    ``early/`` folder beside a ``tas-sb3 bc`` export."""
    recorded = getattr(policy, "metadata", {}).get("weak")
    if recorded:
        return str(recorded)
    early = Path(policy_spec).parent / "early"
    return str(early) if Path(policy_spec).is_dir() and early.is_dir() else None


def table_rows(summaries: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """The paper's layout: one row per executor, SR with CI (and SR1, ... of a multi-stage
    task), MS where the task has a coverage, then smoothness, length and episodes."""
    def pct(s: dict[str, Any], key: str) -> str:
        return f"{100 * s[key]:.1f}%"

    def ci(s: dict[str, Any], key: str) -> str:
        return f"[{100 * s[key + '_ci_low']:.1f}, {100 * s[key + '_ci_high']:.1f}]"

    stages = sorted(int(k[2:]) for k in summaries[0] if k.startswith("sr") and k[2:].isdigit())
    coverage = not all(math.isnan(s["mean_max_coverage"]) for s in summaries)
    columns = ["executor", "SR", "95% CI", *(f"SR{j}" for j in stages[:-1])]
    columns += ["MS"] * coverage + ["speed", "accel", "length", "episodes"]
    rows = []
    for s in summaries:
        row = [s["name"], pct(s, "success_rate"), ci(s, "success"),
               *(f"{pct(s, f'sr{j}')} {ci(s, f'sr{j}')}" for j in stages[:-1])]
        row += [f"{s['mean_max_coverage']:.3f}"] * coverage
        row += [f"{s['mean_speed']:.3f}", f"{s['mean_acceleration']:.3f}",
                f"{s['mean_length']:.1f}", str(s["n_episodes"])]
        rows.append(row)
    return columns, rows


def markdown_table(title: str, summaries: list[dict[str, Any]]) -> str:
    """:func:`table_rows` as a markdown table under ``title``."""
    columns, rows = table_rows(summaries)
    lines = [f"### {title}", "", "| " + " | ".join(columns) + " |",
             "|---|" + "---:|" * (len(columns) - 1)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    import torch
    from rich.console import Console
    from rich.table import Table

    from tas_sb3.chunking import load_chunking_policy
    from tas_sb3.evaluation import evaluate
    from tas_sb3.executors import make_executor
    from tas_sb3.tasks import get_task

    torch.set_num_threads(args.threads)
    if args.resume:
        check_resumable(args)
    agent = None
    if {"tas", "tas-sample"} & set(args.executors):
        if args.selector is None:
            raise SystemExit("the tas executor needs --selector (shipped name or run folder)")
        from tas_sb3.tas.agent import load_selector

        agent = load_selector(args.selector)
    if args.policy is None and agent is None:
        raise SystemExit("pass --policy (or --selector, whose base is then evaluated)")
    policy_spec = args.policy or agent.config.base
    policy = load_chunking_policy(policy_spec) if args.policy else agent.base
    if agent is not None and args.policy is not None:
        check_same_action_units(agent.base, policy, agent.config.base, policy_spec)
    task_name = args.env or getattr(policy, "metadata", {}).get("task")
    if task_name is None:
        raise SystemExit("the checkpoint records no task: pass --env")
    task = get_task(task_name)
    weak = None
    if {"bid-o", "bid-c"} & set(args.executors):
        if not policy.is_stochastic:
            raise SystemExit(f"BID samples many chunks per decision; {policy_spec} is "
                             "deterministic, so BID is undefined for it (the paper omits it)")
        spec = args.weak_policy or weak_policy_spec(policy_spec, policy)
        if spec is None:
            raise SystemExit(f"BID needs a weak policy: {policy_spec} records none; pass "
                             "--weak-policy (an early checkpoint of the same run)")
        weak = load_chunking_policy(spec)

    console = Console()
    summaries = []
    for name in args.executors:
        if name in ("tas", "tas-sample"):
            # tas: the selector's argmax; tas-sample: a draw from its categorical (as in PPO)
            executor = agent.executor(deterministic=name == "tas", base=policy)
        else:
            try:
                executor = make_executor(name, policy, n_action_steps=args.n_action_steps,
                                         weak_policy=weak, ema_m=args.ema_m,
                                         ema_replan_every=args.ema_replan_every,
                                         ema_window=args.ema_window,
                                         bid_samples=args.bid_samples)
            except ValueError as err:
                raise SystemExit(f"{name}: {err}") from None
        before = played_before(args.out / name, args) if args.resume else None
        done = 0 if before is None else before.n_episodes
        if done < args.episodes:
            result = evaluate(executor, task.make_env, args.episodes - done, n_envs=args.n_envs,
                              base_seed=args.seed + done, name=name)
            result = result if before is None else before.followed_by(result)
        else:
            result = before
        summaries.append(result.summary())
        if args.out is not None:
            result.save(args.out / name)

    title = (f"{policy_spec} on {task.name}: {args.episodes} episodes, seeds "
             f"{args.seed}..{args.seed + args.episodes - 1}")
    table = Table(title=title)
    columns, rows = table_rows(summaries)
    for column in columns:
        table.add_column(column, justify="left" if column == "executor" else "right")
    for row in rows:
        table.add_row(*row)
    console.print(table)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        if args.resume:
            # Executors of the folder that this command did not run keep their summaries.
            ran = {s["name"] for s in summaries}
            kept = [s for s in json.loads((args.out / "summary.json").read_text())
                    if s["name"] not in ran]
            summaries = kept + summaries
        (args.out / "summary.json").write_text(json.dumps(summaries, indent=2) + "\n")
        (args.out / "summary.md").write_text(markdown_table(title, summaries))
        # A resumed evaluation keeps the commands it extends, one per line.
        earlier = (args.out / "command.txt").read_text() if args.resume else ""
        (args.out / "command.txt").write_text(earlier + command_line("eval", args) + "\n")
        with (args.out / "summary.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(summaries[0]))
            writer.writeheader()
            writer.writerows(summaries)
        console.print(f"results in {args.out}")
    return 0
