"""Make the PushT env, replay a human demonstration open-loop, and print its coverage.

Run: ``python examples/pusht_replay.py [episode]`` (a few seconds; needs only the package).
"""

import sys

import gymnasium as gym

import tas_sb3  # noqa: F401  (registers tas_sb3/PushT-v0)
from tas_sb3.data import load_pusht_demos


def main(episode: int = 0) -> None:
    demo = load_pusht_demos().episode(episode)
    env = gym.make("tas_sb3/PushT-v0", obs_type="state")
    _, info = env.reset(options={"reset_to_state": demo["state"][0]})
    best = info["coverage"]
    for t, action in enumerate(demo["action"], start=1):
        _, reward, terminated, truncated, info = env.step(action)
        best = max(best, info["coverage"])
        if t % 20 == 0:
            print(f"step {t:3d}: coverage {info['coverage']:.3f}  reward {reward:.3f}")
        if terminated or truncated:
            break
    print(f"episode {episode}: {t} steps, final coverage {info['coverage']:.3f}, best {best:.3f}, "
          f"success {info['is_success']}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 0)
