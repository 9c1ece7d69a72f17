"""Wall-clock timing of jitted calls, and the header every benchmark's JSON carries."""

from __future__ import annotations

import datetime
import os
import statistics
import time
from collections.abc import Callable, Sequence

import jax

from tfdp_jax.files import write_json


def time_call(call: Callable[[], object], rounds: int = 5, min_round_seconds: float = 0.2) -> dict:
    """Times ``call()`` (already compiled) in ``rounds`` rounds of enough calls to last a while.

    Each round runs the call back to back and blocks on the last result, so asynchronous
    dispatch is included once per round, not once per call. Returns seconds per call:
    ``best`` (min over rounds), ``median`` and the raw ``rounds``.
    """
    return time_interleaved([call], rounds, min_round_seconds)[0]


def time_interleaved(calls: Sequence[Callable[[], object]], rounds: int = 5,
                     min_round_seconds: float = 0.2) -> list[dict]:
    """Times several compiled calls in alternating rounds: round r times ``calls[0]``, then
    ``calls[1]``, ..., each as enough calls back to back to last ``min_round_seconds`` (sized by
    one call each first), so that a drift of the machine's speed during the run reaches every
    call alike, and two calls compare round by round (``paired_ratio``). Returns, per call,
    seconds per call: ``best``, ``median`` and the raw ``rounds``."""
    counts = []
    for call in calls:
        start = time.perf_counter()
        jax.block_until_ready(call())
        counts.append(max(1, int(min_round_seconds / max(time.perf_counter() - start, 1e-9))))
    seconds = [[] for _ in calls]
    for _ in range(rounds):
        for call, count, times in zip(calls, counts, seconds):
            start = time.perf_counter()
            for _ in range(count):
                out = call()
            jax.block_until_ready(out)
            times.append((time.perf_counter() - start) / count)
    return [{"best": min(s), "median": statistics.median(s), "rounds": s} for s in seconds]


def paired_ratio(rounds: Sequence[float], baseline_rounds: Sequence[float]) -> float:
    """The median over rounds r of ``rounds[r] / baseline_rounds[r]``: two interleaved calls'
    ratio (``time_interleaved``), each round's pair timed back to back."""
    if len(rounds) != len(baseline_rounds) or not rounds:
        raise ValueError(f"paired rounds must be as many and at least one, got {len(rounds)} "
                         f"and {len(baseline_rounds)}")
    return statistics.median(a / b for a, b in zip(rounds, baseline_rounds))


def compile_seconds(call: Callable[[], object]) -> float:
    """Seconds of the first (compiling) call."""
    start = time.perf_counter()
    jax.block_until_ready(call())
    return time.perf_counter() - start


def run_meta(**extra) -> dict:
    """Date, backend, device name, CPU count, load, JAX version and ``XLA_FLAGS`` of this run."""
    device = jax.devices()[0]
    return {
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "backend": jax.default_backend(), "device": device.device_kind,
        "device_count": jax.device_count(), "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0], "jax": jax.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""), **extra,
    }


def save_rows(meta: dict, rows: list[dict], json_path: str | None) -> None:
    """Writes {"meta", "rows"} to ``json_path`` (if given); the benches call it after every row,
    so that a run stopped early (a device call's time limit) keeps what it measured."""
    if json_path:  # atomically: a bench stopped mid-write keeps the previous rows
        write_json(json_path, {"meta": meta, "rows": rows})


def report(table: str, meta: dict, rows: list[dict], json_path: str | None) -> None:
    """Prints the final table and, if ``json_path``, writes {"meta", "rows"} there."""
    print()
    print(table)
    save_rows(meta, rows, json_path)
