"""Benchmark of the trace-focused field: naive broadcast vs separable vs one online step.

For each image size S x S, trace length T and batch B it times, in microseconds per frame:
  naive       the paper's sum written literally in JAX: T·H·W exponentials, summed over T;
  separable   ``gaussian_field``: Gyᵀ diag(valid) Gx, T·(H + W) exponentials and a matmul
              at ``Precision.HIGHEST`` (float32, its default);
  tf32        the same at ``Precision.DEFAULT`` (TF32 on a GPU, plain float32 on a CPU), with
              its largest error relative to the field's maximum, ``tf32_max_rel_error``;
  accumulate  one ``accumulate_field`` step (add one point; what online inference does);
  numpy       the naive sum in vectorised NumPy float32, one frame at a time (for scale).
Every JAX function is jitted and vmapped over the batch (the naive one maps over the batch in
chunks of frames, ``lax.map(batch_size=...)``, so that no more than --naive-chunk-elements
values of its T·H·W broadcast are live at once); the first call (compilation) is a
warm-up and is excluded; each timing blocks until the result is ready and is the best (minimum)
of several rounds, the estimate least disturbed by other work on a shared machine (the JSON also
keeps the median and the first call's time, which includes compilation). The speed-ups are
naive / separable and the paper's ~1.2 ms / separable.
(The naive sum is a chunked map over frames rather than a plain vmap, whose T·H·W broadcast at
batch 256 takes XLA minutes to compile (``benchmarks/RESULTS.md``); it computes the same
exponentials per frame.)

    python -m benchmarks.field_bench [--quick] [--json FILE]

The same command runs on CPU and GPU (JAX picks the default backend).
"""

from __future__ import annotations

import argparse
import functools

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.timing import compile_seconds, report, run_meta, save_rows, time_call
from tfdp_jax.trace import accumulate_field, gaussian_field

PAPER_FIELD_US = 1200.0  # the paper's reported field rendering time per frame (~1.2 ms)
SIGMA = 4.0


def naive_field(uv, valid, height, width, sigma):
    """Σ_t valid_t exp(-((u - u_t)² + (v - v_t)²) / (2σ²)) as one [H, W, T] broadcast.

    T is the minor axis, so the sum is a row reduction (3x faster on CPU than summing axis 0).
    """
    v = jnp.arange(height, dtype=jnp.float32)[:, None, None]
    u = jnp.arange(width, dtype=jnp.float32)[None, :, None]
    d2 = (u - uv[:, 0]) ** 2 + (v - uv[:, 1]) ** 2
    return jnp.sum(valid * jnp.exp(-d2 / (2.0 * sigma**2)), axis=-1)


def numpy_field(uv, valid, height, width, sigma):
    """The naive sum in vectorised NumPy float32, same layout."""
    v = np.arange(height, dtype=np.float32)[:, None, None]
    u = np.arange(width, dtype=np.float32)[None, :, None]
    d2 = (u - uv[:, 0]) ** 2 + (v - uv[:, 1]) ** 2
    return np.sum(valid * np.exp(-d2 / np.float32(2.0 * sigma**2)), axis=-1)


def bench_config(size, points, batch, args, rng):
    uv = rng.uniform(0, size - 1, size=(batch, points, 2)).astype(np.float32)
    valid = np.ones((batch, points), bool)
    uv_d, valid_d = jax.device_put(uv), jax.device_put(valid)
    row = {"size": size, "points": points, "batch": batch}

    def time_it(name, call, frames=batch):
        row[f"{name}_first_call_s"] = compile_seconds(call)
        times = time_call(call, args.rounds, args.min_round_seconds)
        row[f"{name}_median_us"] = 1e6 * times["median"] / frames
        return 1e6 * times["best"] / frames

    field = functools.partial(gaussian_field, height=size, width=size, sigma=SIGMA)
    separable = jax.jit(jax.vmap(field))
    row["separable_us"] = time_it("separable", lambda: separable(uv_d, valid_d))
    tf32 = jax.jit(jax.vmap(functools.partial(field, precision=jax.lax.Precision.DEFAULT)))
    row["tf32_us"] = time_it("tf32", lambda: tf32(uv_d, valid_d))
    exact = separable(uv_d, valid_d)
    row["tf32_max_rel_error"] = float(jnp.max(jnp.abs(tf32(uv_d, valid_d) - exact)) / jnp.max(exact))

    step = jax.jit(jax.vmap(functools.partial(accumulate_field, sigma=SIGMA)))
    fields = jnp.zeros((batch, size, size), jnp.float32)
    point, point_valid = jax.device_put(uv[:, 0]), jax.device_put(valid[:, 0])
    row["accumulate_us"] = time_it("accumulate", lambda: step(fields, point, point_valid))

    chunk = int(max(1, min(batch, args.naive_chunk_elements // (points * size * size))))
    frame = functools.partial(naive_field, height=size, width=size, sigma=SIGMA)
    naive = jax.jit(lambda uv, valid: jax.lax.map(lambda a: frame(*a), (uv, valid),
                                                  batch_size=chunk))
    row["naive_chunk"] = chunk
    row["naive_us"] = time_it("naive", lambda: naive(uv_d, valid_d))
    row["speedup_vs_naive"] = row["naive_us"] / row["separable_us"]

    if batch == 1:
        row["numpy_us"] = time_it("numpy", lambda: numpy_field(uv[0], valid[0], size, size, SIGMA),
                                  frames=1)
    else:
        row["numpy_us"] = None  # per frame it equals the batch-1 figure (one frame at a time)
    # the paper's figure is one frame's latency: compared with batch 1 only, not a batch's share
    row["speedup_vs_paper"] = PAPER_FIELD_US / row["separable_us"] if batch == 1 else None
    return row


def format_table(rows) -> str:
    cell = lambda x, fmt: "-" if x is None else format(x, fmt)
    lines = ["| size | T | batch | naive µs | separable µs | tf32 µs (error) | accumulate µs | numpy µs "
             "| naive / separable | 1.2 ms / separable |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        numpy_cell = "-" if r["batch"] != 1 else cell(r["numpy_us"], ".1f")
        lines.append(
            f"| {r['size']} | {r['points']} | {r['batch']} | {cell(r['naive_us'], '.1f')} "
            f"| {r['separable_us']:.1f} | {r['tf32_us']:.1f} ({r['tf32_max_rel_error']:.0e}) "
            f"| {r['accumulate_us']:.2f} | {numpy_cell} "
            f"| {cell(r['speedup_vs_naive'], '.1f')} | {cell(r['speedup_vs_paper'], '.1f')} |")
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    """The command line's options (``argv``: the arguments, default ``sys.argv[1:]``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--quick", action="store_true",
                        help="a subset: 128 x 128, T in {100, 300}, batch in {1, 256}")
    parser.add_argument("--sizes", type=int, nargs="+", default=[96, 128, 224])
    parser.add_argument("--points", type=int, nargs="+", default=[100, 300, 1000])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 256])
    parser.add_argument("--naive-chunk-elements", type=int, default=2**26,
                        help="frames per naive chunk = this // (T*H*W), at least 1")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--min-round-seconds", type=float, default=0.01,
                        help="short rounds: the best one is the least disturbed by other load")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    return parser.parse_args(argv)


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.quick:
        args.sizes, args.points, args.batches = [128], [100, 300], [1, 256]

    meta = run_meta(benchmark="field_bench", sigma=SIGMA, paper_field_us=PAPER_FIELD_US,
                    naive_chunk_elements=args.naive_chunk_elements, rounds=args.rounds,
                    unit="microseconds per frame; *_us best of rounds, *_median_us median")
    print(f"# field_bench {meta['date_utc']} on {meta['backend']} ({meta['device']}, "
          f"{meta['cpu_count']} CPUs, load {meta['load_average_1min']:.1f}), jax {meta['jax']}, "
          f"sigma {SIGMA}")
    rng = np.random.default_rng(0)
    rows = []
    for size in args.sizes:
        for points in args.points:
            for batch in args.batches:
                rows.append(bench_config(size, points, batch, args, rng))
                print(format_table(rows[-1:]).splitlines()[-1], flush=True)
                save_rows(meta, rows, args.json)
    report(format_table(rows), meta, rows, args.json)


if __name__ == "__main__":
    main()
