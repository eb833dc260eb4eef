"""Print the PushT fidelity numbers of docs/pusht.md as markdown.

Replays all 206 demonstrations open-loop from their first recorded state and measures the block
error against the recorded states, the keypoint error, the contact-count agreement and, when the
zarr store with the images is given (default: ``../shared/data/pusht/...``), the mean absolute
error of the 96 × 96 render at recorded states.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tas_sb3.data import ReplayBuffer, load_pusht_demos
from tas_sb3.envs import PushTEnv
from tas_sb3.envs.pusht import replay_open_loop
from tas_sb3.envs.pusht_geometry import keypoints_world
from tas_sb3.envs.pusht_render import PushTRenderer

DEFAULT_ZARR = (Path(__file__).resolve().parents[1].parent
                / "shared/data/pusht/pusht_cchi_v7_replay.zarr")
STEPS = (1, 5, 10, 25, 50)


def replay_report(demos) -> str:
    """The block-error table after 1–50 steps, then whole-episode error and outcomes."""
    env = PushTEnv()
    errors: dict[int, list[float]] = {k: [] for k in STEPS}
    episode_worst, best_cover, crossed = [], [], 0
    for e in range(demos.n_episodes):
        ep = demos.episode(e)
        states, covers = replay_open_loop(env, ep["state"][0], ep["action"])
        recorded = ep["state"].astype(np.float64)
        err = np.hypot(*(states[: len(recorded), 2:4] - recorded[:, 2:4]).T)
        for k in STEPS:
            if k < len(err):
                errors[k].append(float(err[k]))
        episode_worst.append(err.max())
        best_cover.append(covers.max())
        crossed += bool(covers.max() > 0.95)
    lines = ["| steps replayed | episodes | median (px) | p90 (px) | max (px) |",
             "|---:|---:|---:|---:|---:|"]
    for k in STEPS:
        err = np.array(errors[k])
        lines.append(f"| {k} | {len(err)} | {np.median(err):.1e} | {np.percentile(err, 90):.1e} "
                     f"| {err.max():.1e} |")
    lines.append(f"\nWhole episodes ({int(demos.episode_ends[-1]):,} recorded steps): largest "
                 f"block error {max(episode_worst):.2g} px, median per-episode largest "
                 f"{np.median(episode_worst):.1e} px; {crossed} of {demos.n_episodes} replays "
                 f"cross 0.95 coverage; median best coverage {np.median(best_cover):.3f}.")
    return "\n".join(lines)


def keypoint_error(demos) -> float:
    """Largest keypoint error (px) at recorded states, from the 4th record of each episode."""
    worst = 0.0
    for e in range(demos.n_episodes):
        ep = demos.episode(e)
        states = ep["state"][3:].astype(np.float64)
        for state, recorded in zip(states, ep["keypoint"][3:], strict=True):
            worst = max(worst, float(np.abs(keypoints_world(*state[2:]) - recorded).max()))
    return worst


def contact_agreement(demos) -> float:
    env = PushTEnv()
    agree = total = 0
    for e in range(demos.n_episodes):
        ep = demos.episode(e)
        env.reset(options={"reset_to_state": ep["state"][0]})
        for t, action in enumerate(ep["action"][:-1]):
            agree += env.step(action)[-1]["n_contacts"] == ep["n_contacts"][t + 1, 0]
            total += 1
    return agree / total


def render_mae(zarr: Path, n_states: int, seed: int) -> tuple[float, float]:
    buf = ReplayBuffer(zarr)
    rows = np.sort(np.random.default_rng(seed).choice(buf.n_steps, n_states, replace=False))
    renderer = PushTRenderer(96)
    maes = [np.abs(renderer.render(s[:2], s[2:]).astype(float) - img).mean()
            for s, img in zip(buf.read_rows("state", rows).astype(np.float64),
                              buf.read_rows("img", rows), strict=True)]
    return float(np.mean(maes)), float(np.max(maes))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--zarr", type=Path, default=DEFAULT_ZARR,
                        help="replay buffer with the recorded images")
    parser.add_argument("--n-states", type=int, default=1000,
                        help="recorded states for the render error")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    demos = load_pusht_demos()
    print("Block position error of the open-loop replay against the recorded states:\n")
    print(replay_report(demos))
    print(f"\nKeypoints at recorded states (t ≥ 3): max error {keypoint_error(demos):.3f} px.")
    print(f"Contact counts equal to the recorded `n_contacts`: {contact_agreement(demos):.1%} "
          "of replayed steps.")
    if args.zarr.exists():
        mean, worst = render_mae(args.zarr, args.n_states, args.seed)
        print(f"96 × 96 render at {args.n_states} recorded states vs the recorded images: mean "
              f"absolute error {mean:.4f} (0–255 scale), worst image {worst:.3f}.")
    else:
        print(f"(render error skipped: {args.zarr} not found)")


if __name__ == "__main__":
    main()
