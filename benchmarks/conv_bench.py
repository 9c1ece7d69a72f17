"""The UNet's convolutions as XLA convolutions vs as im2col matmuls (``ConditionalUnet1D.conv_impl``).

XLA lowers the UNet's 1-D convolutions to cuDNN convolutions, each with its layout conversions,
far from the time of reading their weights; written as matmuls (``tfdp_jax.models.conv1d``) they
become GEMMs. For the preset's UNet and condition width this times, side by side in one run, with
``conv_impl`` "xla" and "matmul" and the same parameters:

  chunk  one DDIM sampling loop at batch 1, the FiLM terms computed once before it and the
         weights cast to the computation dtype once, as ``Policy.predict_action`` does;
  train  one forward and backward pass at ``--batch``: the gradient of the mean-square error of
         the UNet's output w.r.t. its parameters (batched, the condition's FiLM terms included).

    python -m benchmarks.conv_bench [--preset gpu] [--parts chunk train] [--batch 256]
        [--dtype bfloat16] [--chunk-dtype float32] [--rounds 9] [--quick] [--json FILE]

The 'gpu' preset has the paper's networks with a 16-step horizon (16 -> 8 -> 4 in the UNet).
``--quick`` checks the script on a CPU: the smoke preset's UNet, batch 8, 2 rounds, programs
compiled unoptimised (``UNOPTIMISED``: about half the compile time); its timings are not results.
Both impls' calls are compiled, then timed in alternating rounds (``timing.time_interleaved``);
a row's time is the median of its rounds, its speed-up the median of the rounds' ratios of the
xla call's time to its own (``timing.paired_ratio``). The same command runs on CPU and GPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools

import jax
import jax.numpy as jnp

from benchmarks.film_bench import ACTION_DIM, condition_width
from benchmarks.timing import compile_seconds, paired_ratio, report, run_meta, save_rows, time_interleaved
from tfdp_jax.diffusion import make_sampler
from tfdp_jax.jitting import UNOPTIMISED
from tfdp_jax.models import ConditionalUnet1D, cast_weights
from tfdp_jax.models.conv1d import IMPLS
from tfdp_jax.policy.config import DTYPES
from tfdp_jax.policy.network import unet_of
from tfdp_jax.presets import PRESETS

PARTS = ("chunk", "train")


def unet_with(config, impl: str, dtype: str) -> ConditionalUnet1D:
    """The UNet of the policy ``config`` with convolutions ``impl``, computing in ``dtype``."""
    return unet_of(dataclasses.replace(config, unet_conv_impl=impl, dtype=dtype))


def chunk_call(config, impl: str, dtype: str, params, cond, compiler_options=None):
    """() -> a DDIM sample (1, horizon, A): the policy's denoising loop."""
    unet = unet_with(config, impl, dtype)
    sampler = make_sampler("ddim", config.num_train_steps)
    shape = (1, config.prediction_horizon, ACTION_DIM)

    @functools.partial(jax.jit, compiler_options=compiler_options)
    def sample(params, cond, rng):
        conditioning = unet.apply(params, cond, method=ConditionalUnet1D.condition)
        weights = {"params": cast_weights(params["params"], unet.dtype)}
        return sampler.sample(lambda x, t: unet.apply(weights, x, t, conditioning=conditioning), rng, shape)

    return lambda: sample(params, cond, jax.random.key(1))


def train_call(config, impl: str, dtype: str, params, batch: int, compiler_options=None):
    """() -> the gradient of mean((unet(x, t, c) - noise)^2) w.r.t. the parameters at ``batch``."""
    unet = unet_with(config, impl, dtype)
    keys = jax.random.split(jax.random.key(2), 4)
    x = jax.random.normal(keys[0], (batch, config.prediction_horizon, ACTION_DIM))
    noise = jax.random.normal(keys[1], x.shape)
    t = jax.random.randint(keys[2], (batch,), 0, config.num_train_steps)
    cond = jax.random.normal(keys[3], (batch, condition_width(config)))

    @functools.partial(jax.jit, compiler_options=compiler_options)
    def gradient(params, x, t, cond, noise):
        return jax.grad(lambda p: jnp.mean((unet.apply(p, x, t, cond) - noise) ** 2))(params)

    return lambda: gradient(params, x, t, cond, noise)


def bench(config, part: str, dtype: str, batch: int, params, cond, rounds: int,
          compiler_options=None) -> list[dict]:
    """One row per impl: ms per call, the speed-up over "xla" (paired rounds), compile seconds."""
    calls = {impl: chunk_call(config, impl, dtype, params, cond, compiler_options) if part == "chunk"
             else train_call(config, impl, dtype, params, batch, compiler_options) for impl in IMPLS}
    rows = [{"part": part, "impl": impl, "dtype": dtype, "batch": batch, "compile_s": compile_seconds(call)}
            for impl, call in calls.items()]
    times = time_interleaved(list(calls.values()), rounds)
    for row, measured in zip(rows, times):
        row.update(ms=1e3 * measured["median"], rounds_ms=[1e3 * t for t in measured["rounds"]],
                   speedup=paired_ratio(times[0]["rounds"], measured["rounds"]))
    return rows


def format_table(rows: list[dict]) -> str:
    lines = ["| part | impl | dtype | batch | ms per call | speed-up vs xla | compile s |",
             "|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['part']} | {r['impl']} | {r['dtype']} | {r['batch']} | {r['ms']:.2f} | "
                     f"{r['speedup']:.2f}x | {r['compile_s']:.1f} |")
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    """The command line's options (``argv``: the arguments, default ``sys.argv[1:]``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--preset", default="gpu", choices=sorted(PRESETS))
    parser.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS)
    parser.add_argument("--batch", type=int, default=256, help="the train part's batch")
    parser.add_argument("--dtype", default="bfloat16", choices=tuple(DTYPES), help="the train part's dtype")
    parser.add_argument("--chunk-dtype", default="float32", choices=tuple(DTYPES))
    parser.add_argument("--rounds", type=int, default=9, help="interleaved timing rounds per impl")
    parser.add_argument("--quick", action="store_true",
                        help="a CPU check of the script: --preset smoke --batch 8 --rounds 2, unoptimised")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    return parser.parse_args(argv)


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.quick:
        args.preset, args.batch, args.rounds = "smoke", 8, 2
    compiler_options = UNOPTIMISED if args.quick else None
    config = PRESETS[args.preset].policy
    cond = jax.random.normal(jax.random.key(0), (1, condition_width(config)))
    unet = unet_with(config, "xla", "float32")
    sample = jnp.zeros((1, config.prediction_horizon, ACTION_DIM))
    params = jax.jit(unet.init, compiler_options=UNOPTIMISED)(  # runs once
        jax.random.key(3), sample, jnp.zeros((1,), jnp.int32), cond)
    meta = run_meta(benchmark="conv_bench", preset=args.preset, quick=args.quick, down_dims=list(config.down_dims),
                    horizon=config.prediction_horizon, condition_width=cond.shape[1],
                    params=sum(x.size for x in jax.tree.leaves(params)), sampler="ddim",
                    steps=make_sampler("ddim", config.num_train_steps).num_inference_steps,
                    unit="milliseconds per call (median)")
    print(f"# conv_bench {meta['date_utc']} on {meta['backend']} ({meta['device']}), jax {meta['jax']}: "
          f"preset {args.preset}, UNet {config.down_dims}, horizon {config.prediction_horizon}")
    rows = []
    for part in args.parts:
        dtype, batch = (args.chunk_dtype, 1) if part == "chunk" else (args.dtype, args.batch)
        rows.extend(bench(config, part, dtype, batch, params, cond, args.rounds, compiler_options))
        print("\n".join(format_table(rows[-2:]).splitlines()[2:]), flush=True)
        save_rows(meta, rows, args.json)
    report(format_table(rows), meta, rows, args.json)


if __name__ == "__main__":
    main()
