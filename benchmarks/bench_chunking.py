"""Latency of ``predict_chunk`` (batch 1 and 256) and peak memory of BC training, per architecture.

    .venv/bin/python benchmarks/bench_chunking.py [--archs mlp cvae] [--threads 1]
    .venv/bin/python benchmarks/bench_chunking.py --archs --checkpoints peg-insertion-diffusion
    .venv/bin/python benchmarks/bench_chunking.py --archs --image-zarr .../pusht_cchi_v7_replay.zarr
    .venv/bin/python benchmarks/bench_chunking.py --archs --checkpoints pusht-image-diffusion

Each architecture uses its default (paper) config on PushT keypoints (obs 20, c = 2); the
diffusion policy is timed once per DDIM step count (``--diffusion-steps``). The latency is the
median wall time of one call (numpy in, numpy out). The BC memory is the peak
resident set size of a fresh process that loads the demonstrations and trains ``--bc-steps``
steps at batch 256.

With ``--image-zarr`` (default ``$TAS_SB3_PUSHT_ZARR``) the image MLP (default config, PushT's
96 × 96 frames + agent x, y) is measured too: ``predict_chunk`` latency at batch 1 and 64, and
the peak RSS of a fresh process that streams the 25,650 frames into uint8 and trains
``--image-bc-steps`` steps at ``--image-batch`` against the 4 GB goal (the float32 images alone
would be 2.8 GB).

With ``--checkpoints``, shipped bases are timed with their own configs; for a stochastic one,
also drawing ``--samples`` chunks for each of ``--sample-batch`` histories (what BID does at
every decision), one ``sample_chunks`` call against ``predict_chunk`` of the repeated histories.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np
import torch

from tas_sb3.chunking import (
    ARCHITECTURES,
    MinMaxNormalizer,
    MLPConfig,
    MLPPolicy,
    load_chunking_policy,
    sample_chunks,
)
from tas_sb3.data import PUSHT_IMAGE_LAYOUT
from tas_sb3.tasks import PUSHT_ZARR_ENV

_PEAK_MB = """
import resource
def peak():
    # VmHWM: this process's own peak (on Linux ru_maxrss also counts the parent's resident set
    # at the fork that started it).
    try:
        with open("/proc/self/status") as status:
            return next(int(ln.split()[1]) for ln in status if ln.startswith("VmHWM")) / 1024
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
"""

_BC_CHILD = _PEAK_MB + """
import sys, tempfile, torch
from tas_sb3.chunking import ARCHITECTURES, MinMaxNormalizer
from tas_sb3.chunking.bc import BCConfig, train_bc
from tas_sb3.tasks import get_task
from rich.console import Console
arch, steps = sys.argv[1], int(sys.argv[2])
demos = get_task("pusht-keypoints").load_demos()
cls = ARCHITECTURES[arch]
policy = cls(cls.config_class(), MinMaxNormalizer.fit(demos.obs),
             MinMaxNormalizer.fit(demos.actions))
cfg = BCConfig(steps=steps, eval_every=steps, checkpoint_every=steps, early_step=steps)
with tempfile.TemporaryDirectory() as out:
    train_bc(policy, demos.obs, demos.actions, demos.episode_ends, cfg, out,
             console=Console(quiet=True))
print(peak())
"""

_IMAGE_BC_CHILD = _PEAK_MB + """
import json, sys, tempfile, time, torch
from pathlib import Path
from tas_sb3.chunking import MinMaxNormalizer, MLPConfig, MLPPolicy
from tas_sb3.chunking.bc import BCConfig, train_bc
from tas_sb3.chunking.policy import fit_obs_normalizer
from tas_sb3.tasks import get_task
from rich.console import Console
path, steps, batch = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
start = time.perf_counter()
demos = get_task("pusht-image").load_demos_from(path)
load_s, load_peak = time.perf_counter() - start, peak()
config = MLPConfig(obs_shape=demos.obs.shape[1:], image_shape=demos.obs.layout.image_shape)
policy = MLPPolicy(config, fit_obs_normalizer(demos.obs, config.image_shape),
                   MinMaxNormalizer.fit(demos.actions))
cfg = BCConfig(steps=steps, batch_size=batch, eval_every=steps, checkpoint_every=steps,
               early_step=steps)
start = time.perf_counter()
with tempfile.TemporaryDirectory() as out:
    train_bc(policy, demos.obs, demos.actions, demos.episode_ends, cfg, out,
             console=Console(quiet=True))
print(json.dumps({"load_s": round(load_s, 1), "peak_rss_after_load_mb": round(load_peak, 1),
                  "train_s": round(time.perf_counter() - start, 1),
                  "peak_rss_mb": round(peak(), 1)}))
"""


def image_bc(zarr: str, steps: int, batch: int, threads: int) -> dict:
    """Peak RSS of image BC on the real zarr, in a fresh process (its own ``VmHWM``, so
    nothing measured here counts)."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    child = subprocess.run([sys.executable, "-c", _IMAGE_BC_CHILD, zarr, str(steps), str(batch)],
                           capture_output=True, text=True, check=True, env=env)
    result = json.loads(child.stdout.splitlines()[-1])
    return {"arch": "mlp", "obs": "pusht-image", "bc_steps": steps, "bc_batch": batch, **result,
            "goal_mb": 4096, "under_goal": result["peak_rss_mb"] < 4096}


def median_ms(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def random_histories(policy, batch: int, high: float) -> np.ndarray:
    shape = (batch, policy.obs_horizon, *policy.config.obs_shape)
    return np.random.default_rng(0).uniform(0, high, size=shape)


def latency_ms(policy, batch: int, repeats: int, high: float = 512.0) -> float:
    obs = random_histories(policy, batch, high)
    return median_ms(lambda: policy.predict_chunk(obs), repeats)


def samples_ms(policy, batch: int, n: int, repeats: int, high: float) -> dict:
    """``n`` chunks per history for ``batch`` histories (BID's draw), side by side: one
    ``sample_chunks`` call (features once per history) against ``predict_chunk`` of the histories
    repeated ``n`` times (what a policy without ``predict_chunks`` gets)."""
    obs = random_histories(policy, batch, high)
    once = median_ms(lambda: sample_chunks(policy, obs, n), repeats)
    repeated = median_ms(lambda: policy.predict_chunk(np.repeat(obs, n, axis=0)), repeats)
    return {f"samples{n}_b{batch}_ms": round(once, 1),
            f"repeated{n}_b{batch}_ms": round(repeated, 1), "speedup": round(repeated / once, 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--archs", nargs="*", default=sorted(ARCHITECTURES))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--bc-steps", type=int, default=200)
    parser.add_argument("--diffusion-steps", type=int, nargs="+", default=[5, 10, 20])
    parser.add_argument("--image-zarr", default=os.environ.get(PUSHT_ZARR_ENV),
                        help="PushT's pusht_cchi_v7_replay.zarr: also measure the image MLP "
                             f"(default ${PUSHT_ZARR_ENV})")
    parser.add_argument("--image-bc-steps", type=int, default=300)
    parser.add_argument("--image-batch", type=int, default=64)
    parser.add_argument("--checkpoints", nargs="*", default=[],
                        help="also time these shipped bases, at batch 1, 64 (a TAS run's envs) "
                             "and 256, with their own configs")
    parser.add_argument("--samples", type=int, default=20,
                        help="with --checkpoints: for stochastic ones, also time drawing this "
                             "many chunks per history (BID's N; 0: skip)")
    parser.add_argument("--sample-batch", type=int, default=50,
                        help="histories per draw of --samples (the evaluations' 50 envs)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for name in args.checkpoints:
        policy = load_chunking_policy(name)
        print(json.dumps({"checkpoint": name, "arch": policy.arch, **{
            f"latency_b{b}_ms": round(latency_ms(policy, b, args.repeats, high=0.1), 3)
            for b in (1, 64, 256)}}), flush=True)
        if policy.is_stochastic and args.samples:
            print(json.dumps({"checkpoint": name, **samples_ms(
                policy, args.sample_batch, args.samples, max(1, args.repeats // 10), 0.1)}),
                flush=True)
    if args.image_zarr:
        config = MLPConfig(obs_shape=(PUSHT_IMAGE_LAYOUT.size,),
                           image_shape=PUSHT_IMAGE_LAYOUT.image_shape)
        size = PUSHT_IMAGE_LAYOUT.image_size
        policy = MLPPolicy(config, MinMaxNormalizer(np.zeros(size + 2), np.full(size + 2, 255.0)),
                           MinMaxNormalizer(np.zeros(2), np.full(2, 512.0))).eval()
        print(json.dumps({"arch": "mlp", "obs": "pusht-image",
                          "params": sum(p.numel() for p in policy.parameters()),
                          **{f"latency_b{b}_ms": round(latency_ms(policy, b, args.repeats,
                                                                   high=255.0), 3)
                             for b in (1, 64)}}), flush=True)
        print(json.dumps(image_bc(args.image_zarr, args.image_bc_steps, args.image_batch,
                                  args.threads)), flush=True)
    rows = []
    for arch in args.archs:
        cls = ARCHITECTURES[arch]
        config = cls.config_class()
        policy = cls(config, MinMaxNormalizer(np.zeros(20), np.full(20, 512.0)),
                     MinMaxNormalizer(np.zeros(2), np.full(2, 512.0))).eval()
        n_params = sum(p.numel() for p in policy.parameters())
        child = subprocess.run([sys.executable, "-c", _BC_CHILD, arch, str(args.bc_steps)],
                               capture_output=True, text=True, check=True)
        peak_mb = round(float(child.stdout.split()[-1]), 1)
        # Sampler step counts only exist for diffusion; the others are timed once.
        variants = args.diffusion_steps if hasattr(config, "num_inference_steps") else [None]
        for steps in variants:
            if steps is not None:
                config.num_inference_steps = steps
            repeats = args.repeats if steps is None else max(3, args.repeats // steps)
            rows.append({"arch": arch, "sampler_steps": steps, "params": n_params,
                         "horizon": config.horizon,
                         "latency_b1_ms": round(latency_ms(policy, 1, repeats), 3),
                         "latency_b256_ms": round(latency_ms(policy, 256, repeats), 3),
                         "bc_peak_rss_mb": peak_mb})
            print(json.dumps(rows[-1]), flush=True)


if __name__ == "__main__":
    main()
