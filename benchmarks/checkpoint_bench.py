"""Checkpoint save and restore of a TrainState: orbax's one array per leaf vs packed leaves.

    python -m benchmarks.checkpoint_bench [--presets smoke quick] [--variant tfdp] [--rounds 3]
        [--no-per-leaf] [--json FILE]

For each preset's policy networks it builds the TrainState (params, EMA params, AdamW's moments,
step, key), its floating-point leaves drawn from N(0, 0.02^2) (a trained state's values, which
orbax's compression shrinks as little as it does these; an initial state's zero moments compress
to almost nothing), and times, into a fresh temporary folder:
  per leaf  orbax's ``CheckpointManager.save`` / ``restore`` of the TrainState itself (every leaf
            its own tensorstore array, copied before it is written: the format before
            ``tfdp_jax.training.packing``);
  packed    ``save_state`` / ``restore_state`` (one buffer and one size list per dtype, in chunks
            of ``checkpoint.CHUNK_BYTES``, not copied; restored on the host);
  async     the training loop's save: ``save_state`` into an asynchronous manager, timed until it
            returns (the state copied into host memory, the write started), which is what a
            training step waits for; the write is then waited for before the next round.
Each other save waits until the checkpoint is on disk; each time is the best of ``--rounds``
(each round its own step). ``--no-per-leaf`` leaves out the first method (at the paper's size it
takes minutes; the packed save is then the async save's baseline). Runs unchanged on CPU and GPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from benchmarks.infer_bench import workspace_normalizer
from benchmarks.timing import report, run_meta, save_rows
from tfdp_jax.policy import Policy
from tfdp_jax.presets import PRESETS
from tfdp_jax.training import TrainConfig, checkpoint_manager, create_train_state, restore_state, save_state


def _policy(preset: str, variant: str) -> Policy:
    config = dataclasses.replace(PRESETS[preset].policy, variant=variant)
    return Policy(normalizer=workspace_normalizer(), config=config, action_dim=4)


def _best(call, rounds: int) -> float:
    seconds = []
    for i in range(rounds):
        start = time.perf_counter()
        jax.block_until_ready(call(i))
        seconds.append(time.perf_counter() - start)
    return min(seconds)


def _trained_like(state, seed: int = 0):
    """``state`` with each floating-point leaf drawn from N(0, 0.02^2) (on the host: a compiled
    draw per leaf takes minutes to compile), the others kept."""
    rng = np.random.default_rng(seed)
    def draw(x):
        if not jnp.issubdtype(x.dtype, jnp.floating):
            return x
        return jax.device_put((0.02 * rng.standard_normal(x.shape, np.float32)).astype(x.dtype))
    return jax.tree.map(draw, state)


def bench(preset: str, variant: str, rounds: int, per_leaf: bool = True) -> dict:
    config = TrainConfig(keep_checkpoints=rounds + 1)
    state = _trained_like(create_train_state(_policy(preset, variant), config))
    jax.block_until_ready(state)
    like = jax.eval_shape(lambda: state)
    leaves = jax.tree.leaves(state)
    row = {"preset": preset, "variant": variant, "leaves": len(leaves),
           "MB": sum(leaf.nbytes for leaf in leaves) / 1e6}

    if per_leaf:
        with tempfile.TemporaryDirectory() as folder:
            manager = ocp.CheckpointManager(folder, options=ocp.CheckpointManagerOptions(
                max_to_keep=rounds + 1, enable_async_checkpointing=False))
            row["per_leaf_save_s"] = _best(lambda i: manager.save(
                i, args=ocp.args.StandardSave(state), force=True) or manager.wait_until_finished(),
                rounds)
            abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
            row["per_leaf_restore_s"] = _best(lambda i: manager.restore(
                i, args=ocp.args.StandardRestore(abstract)), rounds)

    with tempfile.TemporaryDirectory() as folder:
        manager = checkpoint_manager(folder, config)
        row["packed_save_s"] = _best(lambda i: save_state(manager, state.replace(step=state.step + i)), rounds)
        row["packed_restore_s"] = _best(lambda i: restore_state(manager, like, step=i), rounds)

    with tempfile.TemporaryDirectory() as folder:
        manager = checkpoint_manager(folder, config, asynchronous=True)
        blocking = []
        for i in range(rounds):
            start = time.perf_counter()
            save_state(manager, state.replace(step=state.step + i), wait=False)
            blocking.append(time.perf_counter() - start)
            manager.wait_until_finished()
        manager.close()
        row["async_blocking_s"] = min(blocking)
    if per_leaf:
        row["save_speedup"] = row["per_leaf_save_s"] / row["packed_save_s"]
        row["restore_speedup"] = row["per_leaf_restore_s"] / row["packed_restore_s"]
    return row


def _pair(row: dict, kind: str) -> str:
    """'per leaf / packed (speed-up)' seconds of a save or restore, or '- / packed'."""
    packed = row[f"packed_{kind}_s"]
    if f"per_leaf_{kind}_s" not in row:
        return f"- / {packed:.2f}"
    return f"{row[f'per_leaf_{kind}_s']:.2f} / {packed:.2f} ({row[f'{kind}_speedup']:.0f}x)"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["smoke", "quick"], choices=sorted(PRESETS))
    parser.add_argument("--variant", default="tfdp")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-per-leaf", dest="per_leaf", action="store_false",
                        help="leave out orbax's one array per leaf (minutes at the paper's size)")
    parser.add_argument("--json", default=None, help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    meta, rows = run_meta(command="checkpoint_bench", variant=args.variant), []
    for preset in args.presets:
        rows.append(bench(preset, args.variant, args.rounds, args.per_leaf))
        print(rows[-1], flush=True)
        save_rows(meta, rows, args.json)
    header = ("| preset | leaves | MB | save per leaf / packed (s) | async save blocks (s) "
              "| restore per leaf / packed (s) |")
    lines = [header, "|---|---:|---:|---:|---:|---:|"] + [
        f"| {r['preset']} {r['variant']} | {r['leaves']} | {r['MB']:.1f} | {_pair(r, 'save')} | "
        f"{r['async_blocking_s']:.2f} | {_pair(r, 'restore')} |" for r in rows]
    report("\n".join(lines), meta, rows, args.json)


if __name__ == "__main__":
    main()
