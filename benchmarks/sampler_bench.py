"""Per-step cost of the samplers' `lax.scan`, with a trivial denoiser.

For each sampler (ddpm, ddim, flow with Euler, flow with Heun), batch size B and number of
sampling steps n it times one jitted `sample` call of shape (B, horizon, action_dim) with
denoise_fn(x, t) = tanh(x), so that what is measured is the sampler's own work: the scan, the
per-step key splits and noise draws, and the update arithmetic. (The denoiser is elementwise and
cheap but not linear: with 0.5 x, XLA on CPU shortened the loop and the timings meant nothing.)
A real policy adds its network's cost per evaluation (Heun evaluates it twice per step).
It reports, in microseconds:
  call      one `sample` call (best of several rounds; the JSON also keeps the median);
  per step  (call - dispatch) / n, where dispatch is one call of the jitted denoiser alone on
            the same shape, the fixed cost of launching a jitted function;
and the compile time of the first call (s). All samplers use K = 100 training steps.

    python -m benchmarks.sampler_bench [--quick] [--json FILE]

The same command runs on CPU and GPU (JAX picks the default backend).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

from benchmarks.timing import compile_seconds, report, run_meta, time_call
from tfdp_jax.diffusion import make_sampler

SAMPLERS = {
    "ddpm": dict(kind="ddpm"),
    "ddim": dict(kind="ddim"),
    "flow_euler": dict(kind="flow"),
    "flow_heun": dict(kind="flow", integrator="heun"),
}


def trivial_denoiser(x, t):
    return jnp.tanh(x)


def compile_and_time(fn, arg, args) -> tuple[float, dict]:
    """(first call's seconds, ``time_call`` of the compiled call)."""
    return (compile_seconds(lambda: fn(arg)),
            time_call(lambda: fn(arg), args.rounds, args.min_round_seconds))


def bench_config(name, batch, steps, dispatch_us, args) -> dict:
    options = dict(SAMPLERS[name])
    sampler = make_sampler(options.pop("kind"), 100, steps, **options)
    shape = (batch, args.horizon, args.action_dim)
    sample = jax.jit(lambda rng: sampler.sample(trivial_denoiser, rng, shape))
    compile_s, times = compile_and_time(sample, jax.random.key(0), args)
    call_us = 1e6 * times["best"]
    return {
        "sampler": name, "batch": batch, "steps": steps,
        "denoiser_evaluations": 2 * steps if name == "flow_heun" else steps,
        "call_us": call_us, "call_median_us": 1e6 * times["median"],
        "dispatch_us": dispatch_us, "per_step_us": (call_us - dispatch_us) / steps,
        "compile_s": compile_s,
    }


def dispatch_us(batch, args) -> float:
    x = jnp.zeros((batch, args.horizon, args.action_dim), jnp.float32)
    t = jnp.zeros((batch,), jnp.int32)
    _, times = compile_and_time(jax.jit(lambda x: trivial_denoiser(x, t)), x, args)
    return 1e6 * times["best"]


def format_table(rows) -> str:
    lines = ["| sampler | batch | steps | call µs | dispatch µs | per step µs | compile s |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(
            f"| {r['sampler']} | {r['batch']} | {r['steps']} | {r['call_us']:.1f} "
            f"| {r['dispatch_us']:.1f} | {r['per_step_us']:.2f} | {r['compile_s']:.2f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--quick", action="store_true", help="batch 32 only, 10 steps only")
    parser.add_argument("--samplers", nargs="+", choices=sorted(SAMPLERS), default=list(SAMPLERS))
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 32, 256])
    parser.add_argument("--steps", type=int, nargs="+", default=[10, 100])
    parser.add_argument("--horizon", type=int, default=8)
    parser.add_argument("--action-dim", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--min-round-seconds", type=float, default=0.1)
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args()
    if args.quick:
        args.batches, args.steps = [32], [10]

    meta = run_meta(benchmark="sampler_bench", num_train_steps=100,
                    event_shape=[args.horizon, args.action_dim], rounds=args.rounds,
                    unit="microseconds; call_us best of rounds, call_median_us median; "
                         "compile_s seconds")
    print(f"# sampler_bench {meta['date_utc']} on {meta['backend']} ({meta['device']}, "
          f"{meta['cpu_count']} CPUs, load {meta['load_average_1min']:.1f}), jax {meta['jax']}, "
          f"shape (B, {args.horizon}, {args.action_dim})")
    rows = []
    for batch in args.batches:
        dispatch = dispatch_us(batch, args)
        for name in args.samplers:
            for steps in args.steps:
                rows.append(bench_config(name, batch, steps, dispatch, args))
                print(format_table(rows[-1:]).splitlines()[-1], flush=True)
    report(format_table(rows), meta, rows, args.json)


if __name__ == "__main__":
    main()
