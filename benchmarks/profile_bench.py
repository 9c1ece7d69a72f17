"""Where the time of one action chunk and one training step goes: the device time per XLA op.

    python -m benchmarks.profile_bench [--variants dp tfdp] [--parts chunk train] [--preset paper]
        [--batch 256] [--dtype bfloat16] [--chunk-dtype float32] [--calls 5] [--top 15] [--json FILE]

For each variant and part it compiles the call (``chunk``: one re-planning ``Runner.step`` at
batch 1 with DDIM-10, as ``infer_bench``; ``train``: one pmapped train step at ``--batch``, as
``train_bench``), runs it once, then records ``--calls`` calls with ``jax.profiler.trace`` and
reads the trace back with ``jax.profiler.ProfileData``: every device event that names its XLA op
(the ``hlo_op`` stat of a GPU kernel; on a CPU, of a thunk on the host) is summed per op. It
prints the top ops by time per call with their share, their kernels and a rough category, and
the device time per call beside the wall time per call (on a GPU their ratio says how busy the
device is: at batch 1 the gaps between kernels are launch overhead; on a CPU the ops of parallel
threads add up to more than the wall time). Runs on CPU and GPU; no TensorBoard.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import tempfile
import types

import jax

from benchmarks import infer_bench, train_bench
from benchmarks.timing import compile_seconds, run_meta, save_rows, time_call
from tfdp_jax.data import load_dataset
from tfdp_jax.data.synthetic import write_synthetic_dataset
from tfdp_jax.presets import PRESETS

CATEGORIES = (("convolution", ("convolution", "cudnn", "conv_", "fprop", "dgrad", "wgrad")),
              ("matmul", ("gemm", "dot", "cublas", "matmul")),
              ("copy / transpose", ("copy", "transpose")),
              ("reduction", ("reduce",)),
              ("elementwise fusion", ("fusion",)))
"""Name fragments (of the op or its kernels, lower case) -> category, the first match winning;
a heuristic for the summary line, the op names themselves are exact."""


def category(op: str, kernels) -> str:
    text = " ".join([op, *kernels]).lower()
    for name, fragments in CATEGORIES:
        if any(fragment in text for fragment in fragments):
            return name
    return "other"


def _timed_lines(plane):
    """The lines of ``plane`` holding its kernels: the CUDA streams where a GPU plane has them
    (other lines repeat the same ops as derived views), else every line."""
    lines = list(plane.lines)
    streams = [line for line in lines if line.name.startswith("Stream")]
    return streams or lines


def op_times(profile) -> list[dict]:
    """Total duration per XLA op of a ``jax.profiler.ProfileData``, longest first.

    Events with an ``hlo_op`` stat are counted on the device planes (``/device:...``), or on the
    host planes when no device plane has any (the CPU backend). Returns one dict per (module, op):
    op, module, total_ns, count, kernels (sorted event names), category.
    """
    planes = list(profile.planes)
    device = [p for p in planes if p.name.startswith("/device:")]
    ops = {}
    for chosen in (device, [p for p in planes if p.name.startswith("/host:")]):
        for plane in chosen:
            for line in _timed_lines(plane):
                for event in line.events:
                    stats = dict(event.stats)
                    if "hlo_op" not in stats:
                        continue
                    key = (str(stats.get("hlo_module", "")), str(stats["hlo_op"]))
                    row = ops.setdefault(key, {"module": key[0], "op": key[1], "total_ns": 0.0,
                                               "count": 0, "kernels": set()})
                    row["total_ns"] += float(event.duration_ns)
                    row["count"] += 1
                    row["kernels"].add(event.name)
        if ops:
            break
    rows = sorted(ops.values(), key=lambda r: -r["total_ns"])
    for row in rows:
        row["kernels"] = sorted(row["kernels"])
        row["category"] = category(row["op"], row["kernels"])
    return rows


def profile(call, calls: int) -> list[dict]:
    """``op_times`` of ``calls`` back-to-back calls of the compiled ``call``."""
    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder):
            for _ in range(calls):
                out = call()
            jax.block_until_ready(out)
        (path,) = glob.glob(os.path.join(folder, "**", "*.xplane.pb"), recursive=True)
        return op_times(jax.profiler.ProfileData.from_file(path))


def summarise(ops: list[dict], calls: int, wall_ms: float, top: int) -> dict:
    """Per-call figures of one profiled part: device ms, wall ms, the top ops and the categories."""
    total = sum(r["total_ns"] for r in ops)
    per_call = lambda ns: ns / calls / 1e6
    categories = {}
    for r in ops:
        categories[r["category"]] = categories.get(r["category"], 0.0) + r["total_ns"]
    return {
        "device_ms_per_call": per_call(total), "wall_ms_per_call": wall_ms,
        "ops_per_call": sum(r["count"] for r in ops) / calls,
        "categories": {name: {"ms_per_call": per_call(ns), "share": ns / total if total else 0.0}
                       for name, ns in sorted(categories.items(), key=lambda kv: -kv[1])},
        "top_ops": [{"op": r["op"], "module": r["module"], "category": r["category"],
                     "ms_per_call": per_call(r["total_ns"]), "share": r["total_ns"] / total,
                     "launches_per_call": r["count"] / calls, "kernels": r["kernels"][:5]}
                    for r in ops[:top]],
    }


def chunk_call(variant: str, args):
    """(call, compile seconds) of one re-planning chunk."""
    runner, state, obs = infer_bench.replanning_state(variant, "ddim", args.chunk_dtype, args.image_size)
    rng = jax.random.key(2)
    call = lambda: infer_bench.replanning_step(runner, state, obs, rng)
    return call, compile_seconds(call)


def train_call(variant: str, args, dataset):
    """(call, compile seconds) of one train step, run once."""
    devices = jax.local_devices()[:1]
    settings = types.SimpleNamespace(preset=args.preset, dtype=args.dtype, sampler="ddpm", batch=args.batch)
    compiled, inputs, compile_s, _ = train_bench.compiled_step(variant, settings, dataset, devices)
    state = [inputs[0]]

    def call():  # the step donates its state: carry the new one
        state[0], metrics = compiled(state[0], *inputs[1:])
        return metrics

    jax.block_until_ready(call())
    return call, compile_s


def format_part(row: dict) -> str:
    lines = [f"{row['variant']} {row['part']}: device {row['device_ms_per_call']:.2f} ms of "
             f"{row['wall_ms_per_call']:.2f} ms wall per call, {row['ops_per_call']:.0f} op launches; "
             + ", ".join(f"{name} {100 * c['share']:.0f} %" for name, c in row["categories"].items()),
             "| op | category | ms per call | share | launches | kernels |", "|---|---|---:|---:|---:|---|"]
    for op in row["top_ops"]:
        lines.append(f"| {op['op']} | {op['category']} | {op['ms_per_call']:.3f} | {100 * op['share']:.1f} % "
                     f"| {op['launches_per_call']:.0f} | {', '.join(op['kernels'][:2])} |")
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    """The command line's options (``argv``: the arguments, default ``sys.argv[1:]``)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--variants", nargs="+", default=["dp", "tfdp"],
                        choices=["dp", "dp_histact", "tfdp_trace", "tfdp"])
    parser.add_argument("--parts", nargs="+", default=["chunk", "train"], choices=["chunk", "train"])
    parser.add_argument("--preset", default="paper", choices=sorted(PRESETS),
                        help="the networks of the training step (the chunk has the paper's)")
    parser.add_argument("--batch", type=int, default=256, help="the training step's batch")
    parser.add_argument("--dtype", default="bfloat16", choices=("float32", "bfloat16"),
                        help="the training step's compute dtype")
    parser.add_argument("--chunk-dtype", default="float32", choices=("float32", "bfloat16"))
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--calls", type=int, default=5, help="profiled calls per part")
    parser.add_argument("--top", type=int, default=15, help="ops listed per part")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)

    meta = run_meta(benchmark="profile_bench", **{k: v for k, v in vars(args).items() if k != "json"})
    print(f"# profile_bench {meta['date_utc']} on {meta['backend']} ({meta['device']}), jax {meta['jax']}",
          flush=True)
    dataset = None
    if "train" in args.parts:
        with tempfile.TemporaryDirectory() as folder:
            write_synthetic_dataset(folder, (60, 60), args.image_size)
            dataset = load_dataset(folder, PRESETS[args.preset].policy.rendering)
    rows = []
    for part in args.parts:
        for variant in args.variants:
            if part == "chunk":
                call, compile_s = chunk_call(variant, args)
            else:
                call, compile_s = train_call(variant, args, dataset)
            wall_ms = 1e3 * time_call(call, rounds=3)["median"]
            row = {"variant": variant, "part": part, "compile_s": compile_s,
                   **summarise(profile(call, args.calls), args.calls, wall_ms, args.top)}
            rows.append(row)
            print(format_part(row) + "\n", flush=True)
            save_rows(meta, rows, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
