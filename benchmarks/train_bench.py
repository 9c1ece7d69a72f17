"""Train-step throughput and peak device memory of the four variants.

    python -m benchmarks.train_bench [--preset paper] [--batch 32] [--image-size 128]
        [--dtype float32] [--sampler ddpm] [--steps 20] [--devices N] [--json FILE]

For each variant: a synthetic dataset of the given image size (``tfdp_jax.data.synthetic``), the
pmapped train step of ``tfdp_jax.training`` (sampling its own batch on the device, donating the
state), compile time, then ``--steps`` timed steps after one warm-up step, synchronised with
``block_until_ready``. Peak memory is ``device.memory_stats()['peak_bytes_in_use']`` where the
backend reports it (GPU), "n/a" otherwise (CPU); it is the process's peak so far, so variants run
from the cheapest (dp) up. Runs unchanged on CPU and GPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time

import jax

from tfdp_jax.data import load_dataset
from tfdp_jax.data.synthetic import write_synthetic_dataset
from tfdp_jax.policy import PRESETS, Policy
from tfdp_jax.training import TrainConfig, create_train_state, make_train_step, replicate

VARIANTS = ("dp", "tfdp_trace", "tfdp", "dp_histact")


def peak_memory(device) -> int | None:
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    return None if not stats else stats.get("peak_bytes_in_use")


def bench_variant(variant, args, dataset, devices) -> dict:
    policy_config = dataclasses.replace(PRESETS[args.preset], variant=variant, dtype=args.dtype,
                                        sampler=args.sampler)
    policy = Policy.for_dataset(policy_config, dataset)
    config = TrainConfig(batch_size=args.batch, num_steps=10_000)
    state = replicate(create_train_state(policy, config), devices)
    data = replicate(dataset, devices)
    normalizer = replicate(policy.normalizer, devices)
    step = make_train_step(policy.config, policy.action_dim, config, devices)

    start = time.perf_counter()
    compiled = step.lower(state, data, normalizer).compile()
    compile_s = time.perf_counter() - start
    state, metrics = compiled(state, data, normalizer)
    jax.block_until_ready(metrics)
    start = time.perf_counter()
    for _ in range(args.steps):
        state, metrics = compiled(state, data, normalizer)
    jax.block_until_ready((state, metrics))
    seconds = (time.perf_counter() - start) / args.steps
    params = sum(x.size for x in jax.tree.leaves(jax.tree.map(lambda x: x[0], state.params)))
    peak = peak_memory(devices[0])
    return {"variant": variant, "obs_steps": policy.config.obs_steps, "params": int(params),
            "compile_s": round(compile_s, 2), "step_ms": round(1e3 * seconds, 2),
            "samples_per_s": round(args.batch / seconds, 1),
            "peak_bytes": peak if peak is not None else "n/a"}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    parser.add_argument("--batch", type=int, default=32, help="global batch")
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    parser.add_argument("--sampler", default="ddpm", choices=("ddpm", "ddim", "flow"))
    parser.add_argument("--steps", type=int, default=20, help="timed steps per variant")
    parser.add_argument("--devices", type=int, default=1)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--frames", type=int, default=60, help="frames per synthetic episode")
    parser.add_argument("--json", default=None, help="write the results here")
    args = parser.parse_args(argv)

    devices = jax.local_devices()[:args.devices]
    with tempfile.TemporaryDirectory() as folder:
        write_synthetic_dataset(folder, (args.frames, args.frames), args.image_size)
        dataset = load_dataset(folder, PRESETS[args.preset].rendering)
    print(f"{devices[0].device_kind} x{len(devices)}; preset {args.preset}, batch {args.batch}, "
          f"{args.image_size}x{args.image_size}, {args.dtype}, {args.sampler}, {args.steps} steps")
    print(f"{'variant':<11} {'obs':>3} {'params':>11} {'compile s':>9} {'step ms':>9} "
          f"{'samples/s':>10} {'peak MiB':>9}")
    results = []
    for variant in args.variants.split(","):
        r = bench_variant(variant, args, dataset, devices)
        results.append(r)
        peak = f"{r['peak_bytes'] / 2**20:.0f}" if r["peak_bytes"] != "n/a" else "n/a"
        print(f"{variant:<11} {r['obs_steps']:>3} {r['params']:>11,} {r['compile_s']:>9.1f} "
              f"{r['step_ms']:>9.1f} {r['samples_per_s']:>10.1f} {peak:>9}", flush=True)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump({"device": devices[0].device_kind, "platform": devices[0].platform,
                       "num_devices": len(devices), "date": time.strftime("%Y-%m-%d"),
                       "jax": jax.__version__,
                       "config": {k: v for k, v in vars(args).items() if k != "json"},
                       "results": results}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
