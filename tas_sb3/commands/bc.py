"""``tas-sb3 bc``: behaviour-clone one base policy from a task's demonstrations.

Example::

    tas-sb3 bc --env pusht-keypoints --arch mlp --steps 20000 --seed 0 --out runs/bc/mlp
    tas-sb3 bc ... --hyperparams dropout:0.2 obs_noise:0.01    # config fields, either dataclass
    tas-sb3 bc ... --resume                                    # continue from the last checkpoint
    tas-sb3 bc --env pusht-image --arch mlp --data path/to/pusht_cchi_v7_replay.zarr
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from tas_sb3.commands import parse_key_values


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from tas_sb3.chunking import ARCHITECTURES
    from tas_sb3.tasks import TASKS

    p = subparsers.add_parser("bc", help="train a chunking base policy by behaviour cloning",
                              description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--env", required=True, choices=sorted(TASKS), help="task (demos + env)")
    p.add_argument("--arch", required=True, choices=sorted(ARCHITECTURES), help="architecture")
    p.add_argument("--steps", type=int, default=20_000, help="gradient steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None,
                   help="run folder (default runs/bc/<env>-<arch>-s<seed>)")
    p.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY:VALUE",
                   help="override fields of the policy config or of BCConfig (JSON values)")
    p.add_argument("--data", type=Path, default=None,
                   help="demonstrations from tas-sb3 collect (.npz) instead of the task's own; "
                        "for pusht-image, Diffusion Policy's pusht_cchi_v7_replay.zarr "
                        "(default: $TAS_SB3_PUSHT_ZARR)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tas_sb3.chunking import ARCHITECTURES, MinMaxNormalizer
    from tas_sb3.chunking.bc import BCConfig, train_bc
    from tas_sb3.chunking.policy import fit_obs_normalizer
    from tas_sb3.data import ImageObsStore
    from tas_sb3.tasks import get_task

    task = get_task(args.env)
    policy_cls = ARCHITECTURES[args.arch]
    overrides = parse_key_values(args.hyperparams)
    bc_fields = {f.name for f in dataclasses.fields(BCConfig)}
    policy_fields = {f.name for f in dataclasses.fields(policy_cls.config_class)}
    unknown = sorted(set(overrides) - bc_fields - policy_fields)
    if unknown:
        raise SystemExit(f"unknown hyperparameters {unknown}; policy: {sorted(policy_fields)}, "
                         f"bc: {sorted(bc_fields)}")
    if args.data is not None and task.load_demos_from is not None:
        demos = task.load_demos_from(args.data)
    elif args.data is not None:
        from tas_sb3.tasks import load_npz_demos

        demos = load_npz_demos(args.data)
    else:
        try:
            demos = task.load_demos()
        except FileNotFoundError as exc:
            raise SystemExit(str(exc)) from exc
    policy_kwargs = {k: v for k, v in overrides.items() if k in policy_fields}
    policy_kwargs.setdefault("obs_shape", tuple(demos.obs.shape[1:]))
    if isinstance(demos.obs, ImageObsStore):
        policy_kwargs.setdefault("image_shape", demos.obs.layout.image_shape)
    policy_kwargs.setdefault("action_dim", int(demos.actions.shape[1]))
    config = policy_cls.config_class.from_dict(policy_kwargs)
    bc_cfg = BCConfig(**{**task.bc_defaults,
                         **{k: v for k, v in overrides.items() if k in bc_fields},
                         "steps": args.steps, "seed": args.seed})
    out = args.out or Path("runs/bc") / f"{args.env}-{args.arch}-s{args.seed}"
    policy = policy_cls(config, fit_obs_normalizer(demos.obs, config.image_shape),
                        MinMaxNormalizer.fit(demos.actions))
    run_info = {"task": task.name, "command": "tas-sb3 " + " ".join(sys.argv[1:])}
    train_bc(policy, demos.obs, demos.actions, demos.episode_ends, bc_cfg, out,
             resume=args.resume, run_info=run_info)
    return 0
