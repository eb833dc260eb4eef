"""``tas-sb3 train``: train a TAS selector with PPO over a frozen chunking policy.

Example::

    tas-sb3 train                                   # PushT keypoints, shipped MLP base, minutes
    tas-sb3 train --env tas_sb3/PushT-v0 --obs-type keypoints --base pusht-keypoints-mlp \\
        --k 8 --n-envs 64 --n-timesteps 10000000 --seed 0 --name pusht-long
    tas-sb3 train ... --hyperparams n_epochs:10 gamma:0.995      # PPO overrides (JSON values)
    tas-sb3 train --name pusht-long --n-timesteps 20000000 --resume   # continue a run
    tas-sb3 train --residual joint --init-selector runs/tas/pusht-long  # TAS + residual
    tas-sb3 train --env tas_sb3/PegInsertionNoisy-v0 --n-timesteps 2000000  # MuJoCo, its base

Ends with a table of the base run open-loop (Vanilla-O) vs TAS, on the same evaluation
episodes; everything lands in ``<log-folder>/<name>/`` (see ``tas_sb3.tas.train``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tas_sb3.commands import command_line, parse_key_values


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train", help="train a TAS selector with PPO",
                              description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--env", default=None, help="gymnasium env id (default tas_sb3/PushT-v0)")
    p.add_argument("--obs-type", default=None,
                   help="env obs_type keyword ('none': the env takes none; default: keypoints "
                        "for tas_sb3/PushT-v0, none otherwise)")
    p.add_argument("--base", default=None,
                   help="shipped base name, checkpoint folder, or module:callable (default: "
                        "the env's shipped MLP, e.g. pusht-keypoints-mlp)")
    p.add_argument("--k", type=int, default=None, help="candidates per step (default 8)")
    p.add_argument("--coherence-coef", type=float, default=None, help="λ (default 0)")
    p.add_argument("--temperature", type=float, default=None, help="τ of TASPolicy")
    p.add_argument("--policy", default=None, help="selector policy (default TASPolicy)")
    p.add_argument("--frame-reference", type=int, nargs="*", default=None, metavar="I",
                   help="obs entries candidates are offsets from, one per action dimension "
                        "(-1: none for that one; none given: absolute)")
    p.add_argument("--frame-scale", type=float, nargs="+", default=None, metavar="S",
                   help="candidate divisor in env action units (one, or one per dimension)")
    p.add_argument("--n-envs", type=int, default=None, help="parallel envs (default 64)")
    p.add_argument("--n-timesteps", type=int, default=None, help="env steps to train for")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--finetune", action="store_true",
                   help="the RL FineTune baseline: PPO on the base's own weights, in chunks of k")
    p.add_argument("--synchronous", action="store_true",
                   help="ablation: k chunks sampled from one observation every k steps")
    p.add_argument("--obs-history", action="store_true",
                   help="the selector sees the base's last c observations, not only the current")
    p.add_argument("--sync-episodes", action="store_true",
                   help="one full episode per env per update (the paper's protocol)")
    p.add_argument("--residual", default=None, choices=["none", "base", "tas-frozen", "joint"],
                   help="residual RL: none (TAS), base (residual on the base, open-loop), "
                        "tas-frozen / joint (TAS, then a residual once the rolling success "
                        "passes --residual-threshold, selector frozen or trained jointly)")
    p.add_argument("--residual-scale", type=float, default=None, help="default 0.1")
    p.add_argument("--residual-threshold", type=float, default=None, help="default 0.5")
    p.add_argument("--init-selector", default=None,
                   help="tas-frozen/joint: TAS run folder or shipped selector to start from")
    p.add_argument("--eval-freq", type=int, default=None, help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=None)
    p.add_argument("--final-eval-episodes", type=int, default=None)
    p.add_argument("--log-folder", default="runs/tas")
    p.add_argument("--name", default=None, help="run folder name under --log-folder")
    p.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY:VALUE",
                   help="PPO keyword overrides, or TASTrainConfig fields (JSON values)")
    p.add_argument("--resume", action="store_true",
                   help="continue --name from its latest checkpoint; only --n-timesteps and "
                        "--hyperparams torch_threads, update_threads, vec_env and n_workers "
                        "may differ from the run's config")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from tas_sb3.tas.train import TASTrainConfig, train

    env = args.env or TASTrainConfig.env  # the config's default env, PushT
    if args.obs_type is None:
        obs_type = "keypoints" if env == TASTrainConfig.env else None
    else:
        obs_type = None if args.obs_type.lower() == "none" else args.obs_type
    flags = {"base": args.base, "k": args.k, "coherence_coef": args.coherence_coef,
             "temperature": args.temperature, "policy": args.policy,
             "frame_scale": (None if args.frame_scale is None else args.frame_scale[0]
                             if len(args.frame_scale) == 1 else tuple(args.frame_scale)),
             "n_envs": args.n_envs,
             "n_timesteps": args.n_timesteps, "seed": args.seed, "eval_freq": args.eval_freq,
             "eval_episodes": args.eval_episodes,
             "final_eval_episodes": args.final_eval_episodes,
             "log_folder": args.log_folder, "name": args.name, "residual": args.residual,
             "residual_scale": args.residual_scale,
             "residual_threshold": args.residual_threshold,
             "init_selector": args.init_selector}
    overrides = {key: value for key, value in flags.items() if value is not None}
    if args.frame_reference is not None:
        overrides["frame_reference"] = tuple(args.frame_reference) or None
    if args.sync_episodes:
        overrides["sync_episodes"] = True
    if args.synchronous:
        overrides["synchronous"] = True
    if args.obs_history:
        overrides["obs_history"] = True
    if args.finetune:
        overrides["finetune"] = True
    config_fields = {f.name for f in dataclasses.fields(TASTrainConfig)}
    hyperparams = parse_key_values(args.hyperparams)
    overrides.update({k: v for k, v in hyperparams.items() if k in config_fields})
    ppo = {k: v for k, v in hyperparams.items() if k not in config_fields}
    if ppo:
        overrides["hyperparams"] = ppo
    branched_from: str | None = None
    if args.resume:
        if args.name is None:
            raise SystemExit("--resume needs --name (the run folder under --log-folder)")
        config = TASTrainConfig.load(Path(args.log_folder) / args.name)
        stored = config.to_dict()
        speed = ("torch_threads", "update_threads", "vec_env", "n_workers")
        free = {"n_timesteps", "log_folder", "name", "hyperparams", *speed}
        changed = [key for key, value in overrides.items()  # JSON: tuples compare as lists
                   if key not in free and json.loads(json.dumps(value)) != stored.get(key)]
        changed += [key for key, value in ppo.items() if value != config.hyperparams.get(key)]
        given = {key: value for key, value, flag in (("env", args.env, args.env),
                                                     ("obs_type", obs_type, args.obs_type))
                 if flag is not None}  # only what was passed ("--obs-type none" included)
        changed += [key for key, value in given.items() if value != stored.get(key)]
        if changed:
            raise SystemExit("--resume continues the run's own recipe; it cannot change "
                             f"{', '.join(sorted(changed))} (start a new --name instead)")
        # The run continues where it lies now: a run folder may have been moved, or copied
        # under another name (whose config still names the original, which must stay as is).
        branched_from = config.name if config.name != args.name else None
        config = dataclasses.replace(config, log_folder=args.log_folder, name=args.name)
        if args.n_timesteps is not None:
            config = dataclasses.replace(config, n_timesteps=args.n_timesteps)
        # Threads and processes change the speed of a run, not its recipe (a ShardedVecEnv
        # steps exactly as a DummyVecEnv), so a resumed run may pick its own.
        picked = {key: hyperparams[key] for key in speed if key in hyperparams}
        if picked.get("vec_env", "sharded") != "sharded" and "n_workers" not in picked:
            picked["n_workers"] = None  # the stored worker count went with the sharded env
        if picked:
            config = dataclasses.replace(config, **picked)
    else:
        config = TASTrainConfig.for_env(env, obs_type, **overrides)
    command = command_line("train", args)
    if branched_from is not None:
        # The commands above this line made the run it was copied from.
        command = (f"# cp -r {args.log_folder}/{branched_from} {args.log_folder}/{args.name}"
                   f"  (a copy of the run {branched_from!r}, resumed under its own name)\n"
                   + command)
    train(config, resume=args.resume, command=command)
    return 0
