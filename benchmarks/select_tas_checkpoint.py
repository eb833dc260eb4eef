"""Choose a ``tas-sb3 train`` run's checkpoint on validation seeds, then test it on held-out ones.

PPO's checkpoints differ by several points of success from one to the next, more than 100
periodic-evaluation episodes can resolve. This evaluates the named checkpoints (argmax
selector) on ``--episodes`` episodes seeded ``--seed`` … (default 200000 …, the seeds the
shipped bases were chosen on), writes ``RUN/selection.json``, and evaluates the best one on the
test seeds (``--test-seed`` …, 500 episodes) as a new run folder ``--out`` through
``benchmarks/eval_tas_checkpoint.py``.

    python benchmarks/select_tas_checkpoint.py runs/tas/RUN step_3001856 step_4001280 \
        --out runs/tas/RUN-best
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from stable_baselines3 import PPO

sys.path.insert(0, str(Path(__file__).resolve().parent))
import eval_tas_checkpoint

from tas_sb3.evaluation import evaluate
from tas_sb3.tas.train import TASTrainConfig, load_base, make_env, tas_executor


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("checkpoints", nargs="+", help="names in RUN/checkpoints (no .zip)")
    parser.add_argument("--seed", type=int, default=200_000, help="validation seeds start")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--test-seed", type=int, default=300_000)
    parser.add_argument("--test-episodes", type=int, default=500)
    parser.add_argument("--out", type=Path, required=True, help="run folder of the test")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    config = TASTrainConfig.load(args.run)
    base = load_base(config.base)
    scores = {}
    for name in args.checkpoints:
        model = PPO.load(args.run / "checkpoints" / f"{name}.zip", device="cpu")
        result = evaluate(tas_executor(model, base, config), lambda: make_env(config),
                          args.episodes, n_envs=50, base_seed=args.seed, name=name,
                          progress=False)
        scores[name] = result.summary()
        print(f"{name}: {100 * scores[name]['success_rate']:.1f}% "
              f"[{100 * scores[name]['success_ci_low']:.1f}, "
              f"{100 * scores[name]['success_ci_high']:.1f}]", flush=True)
    best = max(scores, key=lambda n: scores[n]["success_rate"])
    (args.run / "selection.json").write_text(json.dumps(
        {"validation_seed": args.seed, "validation_episodes": args.episodes, "chosen": best,
         "scores": scores}, indent=2) + "\n")
    print(f"chosen: {best}")
    eval_tas_checkpoint.main([str(args.run), best, "--out", str(args.out),
                              "--seed", str(args.test_seed),
                              "--episodes", str(args.test_episodes)])


if __name__ == "__main__":
    main()
