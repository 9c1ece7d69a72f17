"""Train-step throughput and peak device memory of the four variants.

    python -m benchmarks.train_bench [--preset paper] [--batch 32] [--image-size 128]
        [--dtype float32] [--sampler ddpm] [--conv-impls xla matmul] [--steps 20] [--devices N]
        [--json FILE]

For each variant: a synthetic dataset of the given image size (``tfdp_jax.data.synthetic``), the
pmapped train step of ``tfdp_jax.training`` (sampling its own batch on the device, donating the
state), compile time, then ``--steps`` timed steps after one warm-up step, synchronised with
``block_until_ready``. Peak memory is ``device.memory_stats()['peak_bytes_in_use']`` where the
backend reports it (GPU), "n/a" otherwise (CPU); it is the process's peak so far, so variants run
from the cheapest (dp) up. "step MiB" is XLA's own peak for the compiled step (arguments, outputs,
temporaries; ``memory_analysis``), comparable across variants in one process, and the FLOP/s are
XLA's ``cost_analysis`` count over the measured step time, as a fraction of the card's dense peak
(``PEAK_FLOPS``). ``--conv-impls`` gives each variant a row per way of computing the UNet's
convolutions (``PolicyConfig.unet_conv_impl``). Runs unchanged on CPU and GPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time

import jax

from tfdp_jax.data import load_dataset
from tfdp_jax.data.synthetic import write_synthetic_dataset
from tfdp_jax.files import write_json
from tfdp_jax.models.conv1d import IMPLS as CONV_IMPLS
from tfdp_jax.policy import Policy
from tfdp_jax.presets import PRESETS
from tfdp_jax.training import (Hyperparameters, TrainConfig, create_train_state, make_train_step,
                               replicate)

VARIANTS = ("dp", "tfdp_trace", "tfdp", "dp_histact")


PEAK_FLOPS = {"H100": {"float32": 67e12, "bfloat16": 989e12},
              "H200": {"float32": 67e12, "bfloat16": 989e12}}
"""Dense peak FLOP/s of the cards (NVIDIA's SXM data sheets: FP32 without tensor cores, BF16
tensor cores without sparsity); float32 matmuls may run as TF32 (494e12) under JAX's default
precision, so the float32 fraction is an upper bound."""


def peak_memory(device) -> int | None:
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    return None if not stats else stats.get("peak_bytes_in_use")


def compiled_cost(compiled) -> tuple[int | None, float | None]:
    """(XLA's peak buffer bytes of one device's step, its FLOPs), from the compiled executable.

    Unlike the process's peak, this is the step's own footprint (arguments, outputs and
    temporaries), so variants compare directly whatever ran before them.
    """
    def first(x):
        return x[0] if isinstance(x, (list, tuple)) and x else x

    memory, cost = first(compiled.memory_analysis()), first(compiled.cost_analysis())
    peak = getattr(memory, "peak_memory_in_bytes", None) if memory is not None else None
    flops = cost.get("flops") if cost else None
    return (int(peak) if peak else None), (float(flops) if flops else None)


def card_peak_flops(device, dtype: str) -> float | None:
    for name, peaks in PEAK_FLOPS.items():
        if name in device.device_kind:
            return peaks[dtype]
    return None


def compiled_step(variant: str, conv_impl: str, args, dataset, devices):
    """(compiled step, its inputs (state, data, normalizer, hyperparameters), compile seconds,
    policy): ``variant`` with ``args.preset``'s networks, ``args.dtype``, ``args.sampler`` and the
    UNet's convolutions as ``conv_impl``, at global batch ``args.batch`` over ``devices``."""
    policy_config = dataclasses.replace(PRESETS[args.preset].policy, variant=variant, dtype=args.dtype,
                                        sampler=args.sampler, unet_conv_impl=conv_impl)
    policy = Policy.for_dataset(policy_config, dataset)
    config = TrainConfig(batch_size=args.batch, num_steps=10_000)
    inputs = (replicate(create_train_state(policy, config), devices), replicate(dataset, devices),
              replicate(policy.normalizer, devices), replicate(Hyperparameters.of(config), devices))
    step = make_train_step(policy.config, policy.action_dim, config.batch_size, devices)
    start = time.perf_counter()
    compiled = step.lower(*inputs).compile()
    return compiled, inputs, time.perf_counter() - start, policy


def bench_variant(variant, conv_impl, args, dataset, devices) -> dict:
    compiled, (state, data, normalizer, hyperparameters), compile_s, policy = compiled_step(
        variant, conv_impl, args, dataset, devices)
    state, metrics = compiled(state, data, normalizer, hyperparameters)
    jax.block_until_ready(metrics)
    start = time.perf_counter()
    for _ in range(args.steps):
        state, metrics = compiled(state, data, normalizer, hyperparameters)
    jax.block_until_ready((state, metrics))
    seconds = (time.perf_counter() - start) / args.steps
    params = sum(x.size for x in jax.tree.leaves(jax.tree.map(lambda x: x[0], state.params)))
    peak = peak_memory(devices[0])
    step_bytes, flops = compiled_cost(compiled)
    card_flops = card_peak_flops(devices[0], args.dtype)
    return {"variant": variant, "conv_impl": policy.config.conv_impl, "obs_steps": policy.config.obs_steps,
            "params": int(params),
            "compile_s": round(compile_s, 2), "step_ms": round(1e3 * seconds, 2),
            "samples_per_s": round(args.batch / seconds, 1),
            "peak_bytes": peak if peak is not None else "n/a",
            "step_bytes": step_bytes if step_bytes is not None else "n/a",
            "flops_per_step": flops if flops is not None else "n/a",
            "peak_flops_fraction": (round(flops / seconds / card_flops, 4)
                                    if flops and card_flops else "n/a")}


def save_results(args, devices, results) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    write_json(args.json, {"device": devices[0].device_kind, "platform": devices[0].platform,
                           "num_devices": len(devices), "date": time.strftime("%Y-%m-%d"),
                           "jax": jax.__version__,
                           "config": {k: v for k, v in vars(args).items() if k != "json"},
                           "results": results})


def parse_args(argv=None) -> argparse.Namespace:
    """The command line's options (``argv``: the arguments, default ``sys.argv[1:]``)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    parser.add_argument("--batch", type=int, default=32, help="global batch")
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    parser.add_argument("--sampler", default="ddpm", choices=("ddpm", "ddim", "flow"))
    parser.add_argument("--conv-impls", nargs="+", default=["auto"], choices=("auto", *CONV_IMPLS),
                        help="the UNet's convolutions, a row per value and variant (default: auto, "
                             "the library's choice: matmul on the CPU, xla elsewhere)")
    parser.add_argument("--steps", type=int, default=20, help="timed steps per variant")
    parser.add_argument("--devices", type=int, default=1)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--frames", type=int, default=60, help="frames per synthetic episode")
    parser.add_argument("--json", default=None, help="write the results here")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)

    devices = jax.local_devices()[:args.devices]
    with tempfile.TemporaryDirectory() as folder:
        write_synthetic_dataset(folder, (args.frames, args.frames), args.image_size)
        dataset = load_dataset(folder, PRESETS[args.preset].policy.rendering)
    print(f"{devices[0].device_kind} x{len(devices)}; preset {args.preset}, batch {args.batch}, "
          f"{args.image_size}x{args.image_size}, {args.dtype}, {args.sampler}, {args.steps} steps")
    print(f"{'variant':<11} {'convs':<6} {'obs':>3} {'params':>11} {'compile s':>9} {'step ms':>9} "
          f"{'samples/s':>10} {'peak MiB':>9} {'step MiB':>9} {'TFLOP/s':>8} {'of peak':>8}")
    results = []
    for variant, conv_impl in [(v, impl) for v in args.variants.split(",") for impl in args.conv_impls]:
        r = bench_variant(variant, conv_impl, args, dataset, devices)
        results.append(r)
        mib = {k: f"{r[k] / 2**20:.0f}" if r[k] != "n/a" else "n/a" for k in ("peak_bytes", "step_bytes")}
        tflops = (f"{r['flops_per_step'] / r['step_ms'] / 1e9:.1f}"
                  if r["flops_per_step"] != "n/a" else "n/a")
        fraction = (f"{100 * r['peak_flops_fraction']:.1f}%"
                    if r["peak_flops_fraction"] != "n/a" else "n/a")
        print(f"{variant:<11} {r['conv_impl']:<6} {r['obs_steps']:>3} {r['params']:>11,} "
              f"{r['compile_s']:>9.1f} "
              f"{r['step_ms']:>9.1f} {r['samples_per_s']:>10.1f} {mib['peak_bytes']:>9} "
              f"{mib['step_bytes']:>9} {tflops:>8} {fraction:>8}", flush=True)
        if args.json:  # after every variant, so that a run stopped early keeps what it measured
            save_results(args, devices, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
