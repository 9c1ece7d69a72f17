"""The denoising loop with the condition's FiLM terms computed once vs at every step.

The UNet's FiLM layers act on concat(step embedding, condition c); their c-rows, 185 M of the
paper UNet's 429 M parameters at a 6336-wide condition, give the same result at every denoising
step (``tfdp_jax.models.unet``). For each preset's UNet and sampler this times, at batch 1, one
whole sampling loop (``Sampler.sample``) two ways in the same run:

  every step  ``unet(x, t, c)``: what a plain conditional UNet call does, the baseline;
  once        ``conditioning = unet.condition(c)`` before the loop, ``unet(x, t,
              conditioning=...)`` inside it: what ``Policy.predict_action`` does.

    python -m benchmarks.film_bench [--presets quick paper] [--samplers ddim ddpm] [--json FILE]

The same command runs on CPU and GPU.
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp

from benchmarks.timing import compile_seconds, report, run_meta, save_rows, time_call
from tfdp_jax.diffusion import make_sampler
from tfdp_jax.models import ConditionalUnet1D
from tfdp_jax.policy import ObservationEncoder
from tfdp_jax.presets import PRESETS

ACTION_DIM = 4


def condition_width(config) -> int:
    """G, the width of the tfdp variant's condition for ``config``'s networks (observations x
    (4 streams x F + P)), by shape inference of its encoder."""
    config = dataclasses.replace(config, variant="tfdp")
    obs = {s: jax.ShapeDtypeStruct((1, config.obs_steps, *config.crop_size, 3), jnp.float32)
           for s in config.streams}
    obs["ee_pos"] = jax.ShapeDtypeStruct((1, config.obs_steps, 3), jnp.float32)
    encoder = ObservationEncoder(config)
    return jax.eval_shape(lambda o: encoder.init_with_output(jax.random.key(0), o)[0], obs).shape[-1]


def bench(preset: str, sampler_kind: str, rounds: int) -> dict:
    config = PRESETS[preset].policy
    unet = ConditionalUnet1D(down_dims=config.down_dims, kernel_size=config.kernel_size,
                             n_groups=config.n_groups, step_embed_dim=config.step_embed_dim)
    sampler = make_sampler(sampler_kind, config.num_train_steps)
    shape = (1, config.horizon, ACTION_DIM)
    key_params, key_cond, key_noise = jax.random.split(jax.random.key(0), 3)
    cond = jax.random.normal(key_cond, (1, condition_width(config)))
    params = jax.jit(unet.init)(key_params, jnp.zeros(shape), jnp.zeros((1,), jnp.int32), cond)

    @jax.jit
    def every_step(params, cond, rng):
        return sampler.sample(lambda x, t: unet.apply(params, x, t, cond), rng, shape)

    @jax.jit
    def once(params, cond, rng):
        conditioning = unet.apply(params, cond, method=ConditionalUnet1D.condition)
        return sampler.sample(lambda x, t: unet.apply(params, x, t, conditioning=conditioning), rng, shape)

    row = {"preset": preset, "sampler": sampler_kind, "steps": sampler.num_inference_steps,
           "params": sum(x.size for x in jax.tree.leaves(params)), "condition_width": cond.shape[1]}
    for name, loop in (("every_step", every_step), ("once", once)):
        call = lambda: loop(params, cond, key_noise)  # noqa: E731
        row[f"{name}_compile_s"] = compile_seconds(call)
        row[f"{name}_ms"] = 1e3 * time_call(call, rounds, min_round_seconds=0.0)["median"]
    row["speedup"] = row["every_step_ms"] / row["once_ms"]
    return row


def format_table(rows: list[dict]) -> str:
    lines = ["| preset | UNet params | G | sampler | FiLM every step ms | FiLM once ms | speed-up |",
             "|---|---:|---:|---|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['preset']} | {r['params']:,} | {r['condition_width']} | {r['sampler']}-"
                     f"{r['steps']} | {r['every_step_ms']:.2f} | {r['once_ms']:.2f} | "
                     f"{r['speedup']:.2f}x |")
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    """The command line's options (``argv``: the arguments, default ``sys.argv[1:]``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--presets", nargs="+", default=["quick", "paper"], choices=sorted(PRESETS))
    parser.add_argument("--samplers", nargs="+", default=["ddim", "ddpm"], choices=("ddim", "ddpm"))
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    return parser.parse_args(argv)


def main(argv=None) -> None:
    args = parse_args(argv)
    meta = run_meta(benchmark="film_bench", batch=1, unit="milliseconds per sampling loop (median)")
    print(f"# film_bench {meta['date_utc']} on {meta['backend']} ({meta['device']}), jax {meta['jax']}")
    rows = []
    for preset in args.presets:
        for sampler in args.samplers:
            rows.append(bench(preset, sampler, args.rounds))
            print(format_table(rows[-1:]).splitlines()[-1], flush=True)
            save_rows(meta, rows, args.json)
    report(format_table(rows), meta, rows, args.json)


if __name__ == "__main__":
    main()
