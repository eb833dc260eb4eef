"""Trained TAS selectors as one object: the SB3 model, its frozen base, and how to run them.

``load_selector`` reads a shipped selector (``tas_sb3/assets/selectors/<name>/``) or a training
run folder the same way: both hold ``config.json`` (a :class:`TASTrainConfig`) and
``model.zip`` (SB3's format)::

    agent = tas_sb3.load_selector("pusht-keypoints-mlp-tas")
    env = agent.wrap(agent.make_env())          # the env wrapped exactly as in training
    obs, _ = env.reset(seed=0)
    action, _ = agent.model.predict(obs, deterministic=True)
    result = evaluate(agent.executor(), agent.make_env, n_episodes=500)
"""

from __future__ import annotations

import csv
import json
import shutil
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from tas_sb3.chunking.policy import renamed_hint
from tas_sb3.executors.tas import TASExecutor
from tas_sb3.tas.train import (
    METHOD_LABELS,
    TASTrainConfig,
    latest_checkpoint,
    load_base,
    make_env,
    tas_executor,
)
from tas_sb3.tas.vec import TASVecEnvWrapper
from tas_sb3.tas.wrapper import TASWrapper

__all__ = ["TASAgent", "available_selectors", "load_selector", "ship_selector"]


@dataclass
class TASAgent:
    """A trained selector with its base.

    :param model: the SB3 model (PPO) over TAS observations
    :param base: the frozen chunking policy it selects from
    :param config: the training config (env, k, λ, reward, selector inputs)
    """

    model: PPO
    base: Any
    config: TASTrainConfig

    @property
    def k(self) -> int:
        return self.config.k

    def make_env(self) -> gym.Env:
        """A raw task env as training made it (``config.env`` with its obs type and kwargs)."""
        return make_env(self.config)

    def wrap(self, env: gym.Env | VecEnv) -> TASWrapper | TASVecEnvWrapper:
        """``env`` as the selector was trained on it, with the same base, ``k``, coherence
        penalty, reward and ``prev_index``: a :class:`TASWrapper` around a gymnasium env, a
        :class:`TASVecEnvWrapper` around an SB3 ``VecEnv`` (to go on training:
        ``agent.model.set_env(agent.wrap(venv))``, ``venv`` with the run's ``n_envs``)."""
        c = self.config
        if c.residual != "none" or c.finetune:
            raise ValueError(f"this run trained {c.method}, which does not act through a TAS "
                             "wrapper: run it with agent.executor() (the evaluation runner's "
                             "interface)")
        if isinstance(env, VecEnv):
            return TASVecEnvWrapper(env, self.base, **c.tas_kwargs)
        if not isinstance(env, gym.Env):
            raise TypeError(f"agent.wrap takes a gymnasium Env or an SB3 VecEnv, got "
                            f"{type(env).__name__}")
        return TASWrapper(env, self.base, **c.tas_kwargs)

    def executor(self, deterministic: bool = True, base: Any = None) -> TASExecutor:
        """The selector on the evaluation runner's interface (argmax by default), over its own
        base or over ``base`` (e.g. the same weights with another sampler)."""
        return tas_executor(self.model, self.base if base is None else base, self.config,
                            deterministic)


def _shipped_root() -> Path:
    return Path(str(resources.files("tas_sb3").joinpath("assets", "selectors")))


def available_selectors() -> list[str]:
    """Names of the selectors shipped with the package."""
    root = _shipped_root()
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / "model.zip").is_file())


def load_selector(name_or_run_folder: str | Path) -> TASAgent:
    """A shipped selector by name, or a ``tas-sb3 train`` run folder (its ``model.zip``, else
    its latest checkpoint)."""
    folder = Path(name_or_run_folder)
    if not folder.is_dir():
        folder = _shipped_root() / str(name_or_run_folder)
        if not folder.is_dir():
            raise FileNotFoundError(f"no run folder {str(name_or_run_folder)!r} and no shipped "
                                    f"selector of that name{renamed_hint(name_or_run_folder)}; "
                                    f"shipped: {available_selectors()}")
    config = TASTrainConfig.load(folder)
    model_path = folder / "model.zip"
    if not model_path.is_file():
        model_path = latest_checkpoint(folder)
        if model_path is None:
            raise FileNotFoundError(f"{folder} has neither model.zip nor a checkpoint")
    return TASAgent(PPO.load(model_path, device="cpu"), load_base(config.base), config)


def ship_selector(run_folder: str | Path, name: str, base: str | None = None,
                  root: str | Path | None = None) -> Path:
    """Copy a finished run into ``<root>/<name>/`` (default: the package's shipped selectors):
    ``model.zip``, ``config.json``, ``final_eval.json`` and a model card ``README.md`` written
    from them.

    :param run_folder: a ``tas-sb3 train`` run folder with ``model.zip`` and ``final_eval.json``
    :param name: the selector's name (``load_selector(name)``)
    :param base: the shipped name of the run's base, when it was trained from a folder holding
        that same checkpoint (the shipped config must not point into a local folder)
    :param root: where selectors live
    """
    run_folder = Path(run_folder)
    config = TASTrainConfig.load(run_folder)
    final = json.loads((run_folder / "final_eval.json").read_text())
    if base is not None:
        config.base = base
    dest = Path(root) if root is not None else _shipped_root()
    dest = dest / name
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy(run_folder / "model.zip", dest / "model.zip")
    (dest / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    (dest / "final_eval.json").write_text(json.dumps(final, indent=2) + "\n")
    (dest / "README.md").write_text(_model_card(name, config, final, run_folder))
    return dest


def _model_card(name: str, config: TASTrainConfig, final: dict[str, Any],
                run_folder: Path) -> str:
    staged = "sr1" in final["base"]  # a multi-stage task: SR is the whole, SR1 the first stage
    method = final.get("method", "tas")
    method_label = METHOD_LABELS.get(method, method)
    residual = config.residual in ("tas-frozen", "joint")
    runner_only = config.method != "tas"  # what agent.wrap refuses: run it as an executor

    def row(label: str, s: dict[str, Any]) -> str:
        cov = s["mean_max_coverage"]
        sr1 = f" {100 * s['sr1']:.1f}% |" if staged else ""
        return (f"| {label} | {100 * s['success_rate']:.1f}% | [{100 * s['success_ci_low']:.1f}, "
                f"{100 * s['success_ci_high']:.1f}] |{sr1} "
                f"{'—' if cov != cov else f'{cov:.3f}'} |")

    seeds = f"{final['eval_seed']}..{final['eval_seed'] + final['n_episodes'] - 1}"
    wall = "(not recorded)"
    curve = run_folder / "learning_curve.csv"
    if curve.exists():
        with curve.open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if int(r["env_steps"]) <= final["env_steps"]]
        if rows:
            wall = f"{float(rows[-1]['wall_time_s']) / 60:.0f} min on 2 CPU cores (shared)"
    command = (run_folder / "command.txt").read_text().strip() \
        if (run_folder / "command.txt").exists() else "(not recorded)"
    return "\n".join([
        f"# {name}",
        "",
        f"A TAS selector (`{config.policy}`, PPO) over the frozen base `{config.base}` on "
        f"`{config.env}` (`obs_type={config.obs_type}`), k = {config.k}, "
        f"λ = {config.coherence_coef}, τ = {config.temperature}"
        + (f", with a residual (scale {config.residual_scale}; {method_label})." if residual
           else "."),
        "",
        "```python",
        "import tas_sb3",
        *(["from tas_sb3.evaluation import evaluate"] if runner_only else []),
        f'agent = tas_sb3.load_selector("{name}")',
        "result = evaluate(agent.executor(), agent.make_env, n_episodes=100)" if runner_only
        else "env = agent.wrap(agent.make_env())   # as in training",
        "```",
        "",
        f"## Evaluation ({final['n_episodes']} episodes, seeds {seeds}, argmax selection)",
        "",
        "| executor | SR | 95% Wilson CI |" + (" SR1 |" if staged else "") + " mean max coverage |",
        "|---|---|---|" + ("---|" if staged else "") + "---|",
        row(f"base, Vanilla-O ({config.k} actions per chunk)", final["base"]),
        row(method_label, final[method]),
        "",
        "## Training",
        "",
        f"- env steps: {final['env_steps']:,} ({config.n_envs} envs, seed {config.seed})",
        f"- reward: {'sparse success' if config.sparse_reward else 'env reward'}"
        + (f" + potential shaping {config.shaping_coef} × Δ{config.shaping_key}"
           if config.shaping_coef else ""),
        f"- candidate frame: offsets from obs{list(config.frame_reference or [])} / "
        f"{config.frame_scale}; obs normalized: {config.normalize_obs}; "
        f"prev_index: {config.prev_index}; obs history: {config.obs_history}; "
        f"warm start: {config.warm_start_steps:,} steps",
        f"- PPO: {json.dumps(config.ppo_kwargs)}",
        f"- wall time: {wall}",
        "- commands:",
        "",
        "```bash",
        *command.splitlines(),
        "```",
        "",
    ])
