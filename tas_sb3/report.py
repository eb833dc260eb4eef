"""The results page: ``docs/results.md`` from the run folders named in a manifest.

Two steps, one command (``tas-sb3 report``)::

    tas-sb3 report --collect     # run folders (runs/...) -> results/cells.json (the snapshot)
    tas-sb3 report               # results/cells.json -> docs/results.md and docs/figures/

``results/manifest.json`` lists the cells: where each number comes from (an evaluation folder
written by ``tas-sb3 eval --out``, and for trained methods the ``tas-sb3 train`` run folder).
The snapshot keeps, per cell, the evaluation summary (SR, Wilson CI, MS, speed, acceleration,
episodes, seeds), the training facts (env steps, wall time, command) and the learning curve, so
the page and its figures are regenerated exactly from files in the repo; ``--collect`` refreshes
the snapshot where the run folders exist.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["PAPER", "collect", "render"]

PAPER: dict[str, dict[str, tuple[float, float | None]]] = {
    # Table II (PushT, keypoints): executor -> (SR %, MS) per base.
    "pusht/MLP": {"Vanilla-O": (33.0, 0.662), "Vanilla-C": (0.2, 0.222), "EMA": (33.2, 0.678),
                  "TAS": (88.2, 0.921), "FineTune": (2.1, 0.792)},
    "pusht/CVAE": {"Vanilla-O": (39.5, 0.776), "Vanilla-C": (3.7, 0.361), "EMA": (43.8, 0.780),
                   "BID-O": (43.1, 0.793), "BID-C": (5.5, 0.407), "TAS": (95.3, 0.970),
                   "FineTune": (2.3, 0.861)},
    "pusht/VQ-BeT": {"Vanilla-O": (46.0, 0.704), "Vanilla-C": (30.2, 0.560),
                     "EMA": (42.6, 0.651), "BID-O": (43.4, 0.676), "BID-C": (23.1, 0.487),
                     "TAS": (78.1, 0.829)},
    "pusht/DP": {"Vanilla-O": (72.6, 0.938), "Vanilla-C": (64.9, 0.884), "EMA": (74.1, 0.919),
                 "BID-O": (73.3, 0.934), "BID-C": (65.8, 0.877), "TAS": (96.0, 0.980)},
    # Table II, right (Image PushT).
    "pusht-image/MLP": {"Vanilla-O": (32.0, 0.703), "Vanilla-C": (9.7, 0.422),
                        "EMA": (29.7, 0.659), "TAS": (82.8, 0.892), "FineTune": (15.6, 0.800)},
    "pusht-image/VQ-BeT": {"Vanilla-O": (40.2, 0.613), "Vanilla-C": (12.5, 0.364),
                           "EMA": (37.1, 0.581), "BID-O": (45.0, 0.696), "BID-C": (7.0, 0.374),
                           "TAS": (72.3, 0.802)},
    "pusht-image/DP": {"Vanilla-O": (64.9, 0.899), "Vanilla-C": (48.3, 0.796),
                       "EMA": (63.6, 0.858), "BID-O": (65.0, 0.931), "BID-C": (63.0, 0.789),
                       "TAS": (89.9, 0.938)},
    # Tables III-IV (FurnitureBench, MLP base) on our MuJoCo analogues: (SR, None) for one
    # stage, (SR2, SR1) for two (One Leg -> peg-insertion, Lamp -> peg-and-cap, Round Table ->
    # two-pegs; the paper has noisy variants of One Leg and Lamp only).
    "mujoco/peg-insertion, MLP": {"Vanilla-O": (50.2, None), "Vanilla-C": (0.0, None),
                                  "EMA": (43.6, None), "TAS": (74.4, None),
                                  "FineTune": (83.7, None)},
    "mujoco/peg-insertion-noisy, MLP": {"Vanilla-O": (22.8, None), "Vanilla-C": (0.0, None),
                                        "EMA": (22.7, None), "TAS": (68.4, None),
                                        "FineTune": (37.5, None)},
    "mujoco/peg-and-cap, MLP": {"Vanilla-O": (8.2, 19.6), "Vanilla-C": (0.0, 0.0),
                                "EMA": (5.0, 10.5), "TAS": (55.2, 67.8),
                                "FineTune": (44.7, 60.8)},
    "mujoco/peg-and-cap-noisy, MLP": {"Vanilla-O": (5.0, 18.2), "Vanilla-C": (0.0, 0.0),
                                      "EMA": (4.8, 10.7), "TAS": (51.2, 61.7),
                                      "FineTune": (6.8, 20.0)},
    "mujoco/two-pegs, MLP": {"Vanilla-O": (3.8, 74.6), "Vanilla-C": (0.0, 0.0),
                             "EMA": (0.7, 74.2), "TAS": (77.1, 96.6), "FineTune": (7.5, 77.4)},
    # ... and the Diffusion Policy base (BID-O / BID-C as the paper ran them).
    "mujoco/peg-insertion, DP": {"Vanilla-O": (63.8, None), "Vanilla-C": (0.0, None),
                                 "EMA": (53.0, None), "BID-O": (0.0, None),
                                 "BID-C": (62.4, None), "TAS": (78.1, None)},
    "mujoco/peg-insertion-noisy, DP": {"Vanilla-O": (14.1, None), "Vanilla-C": (0.0, None),
                                       "EMA": (14.9, None), "BID-O": (0.0, None),
                                       "BID-C": (18.9, None), "TAS": (63.4, None)},
    "mujoco/peg-and-cap, DP": {"Vanilla-O": (7.2, 11.6), "Vanilla-C": (0.0, 0.0),
                               "EMA": (4.5, 10.5), "BID-O": (0.0, 0.0), "BID-C": (5.4, 11.5),
                               "TAS": (51.6, 61.4)},
    "mujoco/peg-and-cap-noisy, DP": {"Vanilla-O": (2.0, 7.5), "Vanilla-C": (0.0, 0.0),
                                     "EMA": (2.1, 7.9), "BID-O": (0.0, 0.0),
                                     "BID-C": (2.9, 9.1), "TAS": (36.7, 46.3)},
    "mujoco/two-pegs, DP": {"Vanilla-O": (5.4, 60.3), "Vanilla-C": (0.0, 0.0),
                            "EMA": (4.2, 62.9), "BID-O": (0.0, 0.0), "BID-C": (4.0, 71.5),
                            "TAS": (54.7, 92.5)},
    # Table V (selector architectures, PushT + MLP).
    "selector/MLP": {"space-aware (TASPolicy)": (88.2, 0.9205),
                     "implicit MLP": (76.9, 0.8631), "explicit MLP": (58.5, 0.7772)},
}
"""The paper's numbers, shown beside ours."""

ROW_ORDER = ("Vanilla-O", "Vanilla-C", "EMA", "EMA over the TAS candidates (last k chunks)",
             "BID-O", "BID-C", "FineTune", "TAS")
COL_ORDER = ("MLP", "CVAE", "VQ-BeT", "DP")
MUJOCO_ORDER = ("peg-insertion", "peg-insertion-noisy", "peg-and-cap", "peg-and-cap-noisy",
                "two-pegs", "two-pegs-noisy")


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _train_facts(run: Path) -> dict[str, Any]:
    """Env steps, wall time, command and learning curve of a ``tas-sb3 train`` run folder."""
    rows = _read_csv(run / "learning_curve.csv")
    final = json.loads((run / "final_eval.json").read_text()) \
        if (run / "final_eval.json").exists() else {}
    command = (run / "command.txt").read_text().strip().splitlines() \
        if (run / "command.txt").exists() else []
    curve = [{"env_steps": int(r["env_steps"]), "eval_success": float(r["eval_success"]),
              "ci_low": float(r["eval_ci_low"]), "ci_high": float(r["eval_ci_high"])}
             for r in rows if r["eval_success"] != ""]
    steps = final.get("env_steps", int(rows[-1]["env_steps"]))
    # A checkpoint evaluated out of a longer run: the wall time when it was written.
    upto = [r for r in rows if int(r["env_steps"]) <= steps] or rows[:1]
    return {"run": str(run), "env_steps": steps, "wall_time_s": float(upto[-1]["wall_time_s"]),
            "command": command[:1], "curve": [p for p in curve if p["env_steps"] <= steps]}


def collect(manifest: Path, snapshot: Path) -> list[dict[str, Any]]:
    """Read every cell of ``manifest`` from its folders into ``snapshot``; a cell whose folders
    are missing keeps its previous snapshot entry, with the manifest's note and command (or is
    reported missing)."""
    entries = json.loads(manifest.read_text())
    old = {_key(c): c for c in json.loads(snapshot.read_text())} if snapshot.exists() else {}
    cells, missing = [], []
    for entry in entries:
        folder = Path(entry["eval"])
        if not (folder / "summary.json").exists():
            if _key(entry) in old:
                # The manifest's own fields (note, command) are current; the measurements
                # stay those of the snapshot.
                cells.append({**old[_key(entry)], **entry})
            else:
                missing.append(entry)
            continue
        data = json.loads((folder / "summary.json").read_text())
        # tas-sb3 eval writes a list of executors; one evaluation folder (e.g. a train run's
        # final_eval/<method>/) holds one summary.
        summaries = {s["name"]: s for s in (data if isinstance(data, list) else [data])}
        if entry["executor"] not in summaries:
            raise ValueError(f"{folder}/summary.json has no executor {entry['executor']!r}; "
                             f"it has {sorted(summaries)}")
        summary = dict(summaries[entry["executor"]])
        if summary.get("base_seed") is None:
            summary["base_seed"] = entry.get("seed")
        command = (folder / "command.txt").read_text().strip() \
            if (folder / "command.txt").exists() else entry.get("command", "")
        run_commands = Path(entry.get("train", "")) / "command.txt"
        if not (folder / "command.txt").exists() and entry.get("train") and run_commands.exists():
            # A checkpoint evaluated out of its run: the evaluation's own command.
            evals = [line for line in run_commands.read_text().splitlines()
                     if line.startswith("python benchmarks/")]
            command = evals[-1] if evals else command
        cell = {**entry, "summary": summary, "eval_command": command}
        if entry.get("train"):
            cell["training"] = _train_facts(Path(entry["train"]))
        cells.append(cell)
    snapshot.parent.mkdir(parents=True, exist_ok=True)
    snapshot.write_text(json.dumps(cells, indent=1) + "\n")
    if missing:
        names = ", ".join(f"{m['table']}/{m['col']}/{m['row']}" for m in missing)
        raise FileNotFoundError(f"no evaluation folder for: {names}")
    return cells


def _key(entry: dict[str, Any]) -> tuple[str, str, str]:
    return (entry["table"], entry["col"], entry["row"])


def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def _num(x: float, digits: int = 2) -> str:
    """A metric for a table: "—" when it was not measured (NaN), small values to 3 figures."""
    if x != x:  # NaN
        return "—"
    return f"{x:.3g}" if 0 < abs(x) < 0.1 else f"{x:.{digits}f}"


def _cell_line(cell: dict[str, Any], paper: tuple[float, float | None] | None,
               stages: bool) -> str:
    """One table row; ``stages``: the second metric is SR1 (a two-stage task), not MS."""
    s = cell["summary"]
    seeds = (f"{s['base_seed']}..{s['base_seed'] + s['n_episodes'] - 1}"
             if s.get("base_seed") is not None else "?")
    train = cell.get("training")
    steps = f"{train['env_steps']:,}" if train else "—"
    wall = f"{train['wall_time_s'] / 60:.0f} min" if train else "—"
    paper_sr = f"{paper[0]:.1f}%" if paper else "—"
    if stages:
        second = _pct(s["sr1"]) if "sr1" in s else "—"
        paper_second = f"{paper[1]:.1f}%" if paper and paper[1] is not None else "—"
    else:
        second = _num(s["mean_max_coverage"], 3)
        paper_second = f"{paper[1]:.3f}" if paper and paper[1] is not None else "—"
    return (f"| {cell['row']} | {_pct(s['success_rate'])} | [{_pct(s['success_ci_low'])}, "
            f"{_pct(s['success_ci_high'])}] | {second} | "
            f"{_num(s['mean_speed'])} | {_num(s['mean_acceleration'])} | {s['n_episodes']} | "
            f"{seeds} | {steps} | {wall} | {paper_sr} | {paper_second} |")


def _table(title: str, cells: Sequence[dict[str, Any]], paper: dict[str, Any]) -> list[str]:
    stages = any("sr1" in c["summary"] for c in cells)
    second = "SR1" if stages else "MS"
    sr = "SR (= SR2)" if stages else "SR"
    lines = [f"### {title}", "",
             f"| method | {sr} | 95% CI | {second} | speed | accel | episodes | seeds "
             f"| env steps (RL) | RL wall time | paper SR | paper {second} |",
             "|---|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|"]
    order = {name: i for i, name in enumerate(ROW_ORDER)}

    def rank(cell: dict[str, Any]) -> tuple[int, int, str]:
        # The base first, then the paper's row order, then the rest as listed.
        return (0 if cell["row"].startswith("base") else 1,
                order.get(cell["row"], len(order)), "")

    for cell in sorted(cells, key=rank):
        lines.append(_cell_line(cell, paper.get(cell["row"]), stages))
    lines.append("")
    for c in cells:
        if c.get("note"):
            lines.append(f"- {c['row']}: {c['note']}")
    commands = list(dict.fromkeys(c["eval_command"] for c in cells if c.get("eval_command")))
    trains = list(dict.fromkeys(c["training"]["command"][0] for c in cells
                                if c.get("training") and c["training"]["command"]))
    # A resumed evaluation (``tas-sb3 eval --resume``) records one command per part.
    lines += ["- evaluated by " + ", extended by ".join(f"`{part}`" for part in cmd.splitlines())
              for cmd in commands]
    lines += [f"- trained by `{cmd}`" for cmd in trains]
    lines.append("")
    return lines


def _plot_curves(groups: dict[str, list[dict[str, Any]]], path: Path, title: str,
                 levels: dict[str, float] | None = None) -> None:
    """Success against env steps per group (with CIs); ``levels``: untrained rows (the base)
    as dashed horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for label, curve in groups.items():
        if not curve:
            continue
        x = [p["env_steps"] for p in curve]
        y = [100 * p["eval_success"] for p in curve]
        lo = [100 * max(p["eval_success"] - p["ci_low"], 0) for p in curve]
        hi = [100 * max(p["ci_high"] - p["eval_success"], 0) for p in curve]
        ax.errorbar(x, y, yerr=[lo, hi], fmt="o-", capsize=2, label=label)
    for label, rate in (levels or {}).items():
        ax.axhline(100 * rate, linestyle="--", color="gray", label=label)
    ax.set(xlabel="env steps", ylabel="success rate (%)", ylim=(0, 100), title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _analogue(col: str) -> str:
    """Which FurnitureBench task a MuJoCo column ("peg-and-cap-noisy, MLP") stands for."""
    task = col.split(",")[0]
    names = {"peg-insertion": "One Leg", "peg-and-cap": "Lamp", "two-pegs": "Round Table"}
    name = names.get(task.removesuffix("-noisy"), task)
    if not task.endswith("-noisy"):
        return f"{name} analogue"
    if name in ("One Leg", "Lamp"):
        return f"{name} Noise analogue"
    return f"{name} analogue with noise; the paper adds noise to One Leg and Lamp only"


def _slug(text: str) -> str:
    """``"PushT, MLP"`` -> ``"pusht-mlp"`` (figure file names)."""
    return "-".join("".join(ch if ch.isalnum() else " " for ch in text.lower()).split())


def render(snapshot: Path, out: Path, figures: Path, intro: str = "") -> str:
    """``out`` (markdown) and the figures from the snapshot; returns the markdown."""
    cells = json.loads(snapshot.read_text())
    tables: dict[str, list[dict[str, Any]]] = {}
    for cell in cells:
        tables.setdefault(f"{cell['table']}/{cell['col']}", []).append(cell)
    lines = ["# Results", "",
             "Generated by `tas-sb3 report` from `results/cells.json` (refresh it from the run "
             "folders with `tas-sb3 report --collect`); do not edit by hand.", ""]
    if intro:
        lines += [intro.strip(), ""]
    titles = {"pusht": "PushT (keypoints), base {col} — paper Table II",
              "pusht-image": "Image PushT, base {col} — paper Table II (right)",
              "selector": "Selector architectures, PushT + {col} — paper Table V",
              "coherence": "Coherence penalty λ, PushT + {col} — paper Table VI (on One Leg)",
              "sync": "Synchronous candidates vs TAS, PushT + {col} — paper Fig. 5",
              "codes": "Sampled or most likely codes, PushT + {col} (not in the paper)",
              "k": "Number of candidates k, PushT + {col} (not in the paper's tables)",
              "ema": "Window of ACT's temporal ensemble (EMA), PushT + {col} (not in the paper)",
              "protocol": "PPO rollouts per update, PushT + {col} (the paper's §V protocol)",
              "discount": "PPO discount γ, PushT + {col} (ResiP's γ = 0.999, whose protocol the "
                          "paper follows)",
              "reward": "Training reward, PushT + {col} (the paper's sparse success reward, or "
                        "with potential-based coverage shaping)",
              "exploration": "PPO exploration, PushT + {col}: entropy bonus and selector "
                             "temperature τ (not in the paper)",
              "inputs": "Selector inputs, PushT + {col} (not in the paper)",
              "residual": "Residual RL, {col} — paper Fig. 7",
              "mujoco": "MuJoCo {col} ({analogue}) — paper Tables III–IV"}
    def order(key: str) -> tuple[int, int, str]:
        table, col = key.split("/", 1)
        cols = [*COL_ORDER, *(f"{task}, {arch}" for task in MUJOCO_ORDER for arch in ("MLP", "DP"))]
        col = col.split(":")[0]        # "peg-and-cap-noisy, MLP: noisy demos" sits by its base
        return (list(titles).index(table) if table in titles else len(titles),
                cols.index(col) if col in cols else len(cols), key)

    for key in sorted(tables, key=order):
        table, col = key.split("/", 1)
        title = titles.get(table, "{col}").format(col=col, analogue=_analogue(col))
        lines += _table(title, tables[key], PAPER.get(key.split(":")[0], {}))
        if table == "residual":
            curves = {c["row"]: c["training"]["curve"] for c in tables[key] if c.get("training")}
            levels = {c["row"]: c["summary"]["success_rate"] for c in tables[key]
                      if not c.get("training")}
            name = f"residual-{_slug(col)}-curves.png"
            _plot_curves(curves, figures / name, title.split(" — ")[0], levels)
            lines += [f"![{title}](figures/{name})", ""]
    tas = {col: c["training"]["curve"] for key, group in tables.items()
           for c in group if key.startswith("pusht/") and c["row"] == "TAS"
           and c.get("training") for col in [key.split("/", 1)[1]]}
    if tas:
        _plot_curves(tas, figures / "pusht-tas-curves.png",
                     "TAS on PushT (keypoints): evaluation success vs env steps")
        lines += ["### TAS success against env steps, all PushT bases", "",
                  "Periodic evaluations of each run (argmax selector, 100 episodes on seeds "
                  "100000 …), so each point is noisier than the tables' 500 episodes. The paper "
                  "trains 76.8M env steps per run.", "",
                  "![TAS curves](figures/pusht-tas-curves.png)", ""]
    text = "\n".join(lines).rstrip() + "\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return text
