"""Which episodes fail under each of several evaluations on the same seeds, and how many in common.

Do two selectors (or a selector and its base) fail on the same start states — hard episodes —
or on different ones, as sampling noise would make them? Reads the runner's per-episode logs::

    python benchmarks/failure_overlap.py runs/tas/s7-dp-final/final_eval/tas \
        runs/tas/s7-dp-3m/final_eval/tas runs/tas/s7-dp-3m/final_eval/base

Prints each evaluation's failures (with their mean length and max coverage, and how far they
got: *stalled* — the block never covered 10% of the goal —, partial, or a near miss at 80%
coverage or more), the failures each pair shares, and the count expected if the two failed
independently at their own rates. For each pair it also compares the two on the same
episodes: the seeds only one of them solves and the exact McNemar test on those (two-sided p),
a paired test that is sharper than comparing the two success intervals when both ran the same
seeds.

``--common-seeds`` compares evaluations of different lengths on the seeds they all ran (e.g. a
500-episode one against the first 200 of the same seeds).

``--pusht-start`` adds, for PushT, success and stalls by how far the T starts from the goal's
orientation (each seed's first state, from a reset of ``tas_sb3/PushT-v0``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
from pathlib import Path


def failures(folder: Path) -> tuple[dict[int, dict], set[int]]:
    """Episodes of ``folder/episodes.json`` by seed, and the seeds that failed."""
    path = folder / "episodes.json"
    if not path.is_file():
        raise SystemExit(f"{folder} holds no episodes.json (an evaluation runner output folder)")
    episodes = {e["seed"]: e for e in json.loads(path.read_text())}
    return episodes, {seed for seed, e in episodes.items() if not e["success"]}


STALLED, NEAR_MISS = 0.1, 0.8
"""Max-coverage bounds of a failure's classes: under ``STALLED`` the block never reached the
goal; from ``NEAR_MISS`` on it nearly covered it."""


def failure_classes(episodes: dict[int, dict], failed: set[int]) -> dict[str, int]:
    """Failures by the max coverage they reached: stalled, partial, near miss."""
    cover = [episodes[s]["max_coverage"] for s in failed]
    stalled = sum(c < STALLED for c in cover)
    near = sum(c >= NEAR_MISS for c in cover)
    return {"stalled": stalled, "partial": len(cover) - stalled - near, "near miss": near}


def start_angle_errors(seeds: list[int]) -> dict[int, float]:
    """Degrees between the T's first orientation and the goal's, for each PushT seed."""
    import gymnasium as gym

    import tas_sb3  # noqa: F401  (registers the env)
    from tas_sb3.envs.pusht_geometry import GOAL_POSE

    env = gym.make("tas_sb3/PushT-v0", obs_type="state")
    errors = {}
    for seed in seeds:
        angle = float(env.reset(seed=seed)[0][4])
        errors[seed] = math.degrees(abs((angle - GOAL_POSE[2] + math.pi) % (2 * math.pi)
                                        - math.pi))
    return errors


def mcnemar_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value: under equal success rates, each episode that exactly
    one of the two solves is a fair coin, so ``min(only_a, only_b)`` is Binomial(n, 1/2)."""
    n, k = only_a + only_b, min(only_a, only_b)
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n) if n else 1.0


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("evals", type=Path, nargs="+", help="evaluation output folders")
    parser.add_argument("--pusht-start", action="store_true",
                        help="success and stalls by the T's starting angle error (PushT)")
    parser.add_argument("--common-seeds", action="store_true",
                        help="keep only the seeds that every evaluation ran")
    args = parser.parse_args(argv)
    runs = {str(folder): failures(folder) for folder in args.evals}
    seeds = [set(episodes) for episodes, _ in runs.values()]
    if args.common_seeds:
        common = set.intersection(*seeds)
        if not common:
            raise SystemExit("the evaluations have no seed in common")
        runs = {name: ({s: e for s, e in episodes.items() if s in common}, failed & common)
                for name, (episodes, failed) in runs.items()}
        seeds = [common] * len(runs)
        print(f"on the {len(common)} seeds they all ran ({min(common)}..{max(common)})")
    if any(s != seeds[0] for s in seeds):
        raise SystemExit("the evaluations ran different seeds: overlaps would mean nothing "
                         "(--common-seeds compares them on the seeds they share)")
    n = len(seeds[0])
    for name, (episodes, failed) in runs.items():
        length = statistics.mean(episodes[s]["length"] for s in failed) if failed else 0.0
        cover = statistics.mean(episodes[s]["max_coverage"] for s in failed) if failed else 0.0
        classes = ", ".join(f"{k} {v}" for k, v in failure_classes(episodes, failed).items())
        print(f"{name}: {len(failed)} of {n} failed (mean length {length:.0f}, "
              f"mean max coverage {cover:.3f}; {classes})")
    if args.pusht_start:
        errors = start_angle_errors(sorted(seeds[0]))
        for lo in range(0, 180, 45):
            block = [s for s, e in errors.items() if lo <= e < lo + 45 or (lo == 135 and e == 180)]
            cells = []
            for episodes, failed in runs.values():
                ok = sum(s not in failed for s in block)
                stalled = sum(s in failed and episodes[s]["max_coverage"] < STALLED for s in block)
                cells.append(f"{ok / len(block):.0%} ({stalled} stalled)" if block else "-")
            print(f"   T starts {lo}-{lo + 45} deg from the goal's angle, {len(block)} episodes: "
                  + " | ".join(cells))
    for (a, (_, fa)), (b, (_, fb)) in itertools.combinations(runs.items(), 2):
        print(f"{a} & {b}: {len(fa & fb)} failures in common "
              f"({len(fa) * len(fb) / n:.1f} expected if independent)")
        only_a, only_b = len(fb - fa), len(fa - fb)
        print(f"   solved by {a} only: {only_a}, by {b} only: {only_b} "
              f"(exact McNemar p = {mcnemar_p(only_a, only_b):.2g})")


if __name__ == "__main__":
    main()
