"""Renders per second of ``tfdp_jax.sim.render`` on a ~30-geom tabletop scene.

Usage (from the repository root, on CPU or GPU unchanged):

    python -m benchmarks.render_bench [--sizes 64,128] [--batches 1,16] [--json FILE]

For each image size and batch B it times one jitted call that renders B envs (vmapped over a
batch of MJX data, each env seen from its own camera) and reports images per second and
milliseconds per call (wall time, median), the CPU time per image (all threads of this process,
which other load on a shared machine disturbs less) and the first call's time (compile + run).
As a baseline it times ``vmap(mjx.ray)`` over the same pixels (method ``mjx_ray``: depth and
geom id only, no shading).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from tfdp_jax.files import write_json
from tfdp_jax.sim.render import camera_rays, render
from tfdp_jax.trace import Camera


def tabletop_xml() -> str:
    """Floor, table, a keyboard of 8 keys, a 7-link arm of capsules and joint spheres, a hand
    with two fingers, a bin and a ball: 30 geoms of the types an FR3 task scene uses."""
    keys = "".join(
        f'<geom type="box" size="0.018 0.018 0.008" pos="{0.3 + 0.04 * (i % 4):.3f} '
        f'{-0.06 + 0.04 * (i // 4):.3f} 0.235" rgba="0.9 0.9 0.9 1"/>' for i in range(8))
    links = "".join(
        f'<geom type="capsule" fromto="0 0 {0.12 * i:.2f} {0.03 * i:.2f} 0 {0.12 * (i + 1):.2f}" '
        f'size="0.045" material="arm"/><geom type="sphere" size="0.055" '
        f'pos="{0.03 * i:.2f} 0 {0.12 * i:.2f}" material="joint"/>' for i in range(7))
    return f"""
<mujoco>
  <asset>
    <material name="arm" rgba="0.92 0.92 0.95 1"/>
    <material name="joint" rgba="0.2 0.2 0.22 1"/>
  </asset>
  <worldbody>
    <geom type="plane" size="2 2 0.1" rgba="0.5 0.45 0.4 1"/>
    <geom type="box" size="0.4 0.35 0.1" pos="0.45 0 0.1" rgba="0.6 0.45 0.3 1"/>
    <geom type="box" size="0.1 0.06 0.01" pos="0.36 -0.02 0.21" rgba="0.15 0.15 0.15 1"/>
    {keys}
    <body pos="0 0 0.2">
      <freejoint/>
      {links}
      <geom type="box" size="0.02 0.08 0.02" pos="0.21 0 0.86" material="arm"/>
      <geom type="box" size="0.01 0.01 0.03" pos="0.21 0.03 0.81" material="joint"/>
      <geom type="box" size="0.01 0.01 0.03" pos="0.21 -0.03 0.81" material="joint"/>
    </body>
    <geom type="box" size="0.08 0.08 0.04" pos="0.6 0.2 0.24" rgba="0.2 0.4 0.8 1"/>
    <geom type="sphere" size="0.025" pos="0.55 -0.2 0.225" rgba="0.9 0.2 0.2 1"/>
  </worldbody>
</mujoco>
"""


def mjx_ray_baseline(model, data, camera):
    """Depth-along-ray and geom id per pixel from ``mujoco.mjx.ray`` vmapped over pixels."""
    origin, directions = camera_rays(camera)
    cast = jax.vmap(lambda vec: mjx.ray(model, data, origin, vec))
    dist, geom_id = cast(directions.reshape(-1, 3))
    shape = (camera.height, camera.width)
    return dist.reshape(shape), geom_id.reshape(shape)


METHODS = {"render": render, "mjx_ray": mjx_ray_baseline}


def time_call(fn, *args, repeats: int) -> dict:
    """Seconds of ``fn(*args)``: the first call (compile + run), then the median over ``repeats``
    calls of wall time and of this process's CPU time (all threads; robust to other load)."""
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    wall, cpu = [], []
    for _ in range(repeats):
        start_wall, start_cpu = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn(*args))
        wall.append(time.perf_counter() - start_wall)
        cpu.append(time.process_time() - start_cpu)
    return dict(first_call_s=first, wall_s=float(np.median(wall)), cpu_s=float(np.median(cpu)))


def bench(sizes, batches, repeats, methods):
    m = mujoco.MjModel.from_xml_string(tabletop_xml())
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    model, data = mjx.put_model(m), mjx.put_data(m, d)
    rows = []
    for size in sizes:
        for batch in batches:
            eyes = np.stack([np.array([1.3, -0.6 + 1.2 * i / max(batch - 1, 1), 1.1])
                             for i in range(batch)])
            cameras = jax.vmap(lambda eye: Camera.look_at(
                eye, jnp.array([0.45, 0.0, 0.25]), jnp.array([0.0, 0.0, 1.0]), 55.0, size, size)
            )(jnp.asarray(eyes, jnp.float32))
            datas = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), data)
            for method in methods:
                fn = METHODS[method]
                t = time_call(jax.jit(jax.vmap(fn, in_axes=(None, 0, 0))),
                              model, datas, cameras, repeats=repeats)
                rows.append(dict(method=method, size=size, batch=batch,
                                 ms_per_call=1e3 * t["wall_s"], images_per_s=batch / t["wall_s"],
                                 cpu_ms_per_image=1e3 * t["cpu_s"] / batch,
                                 first_call_s=t["first_call_s"]))
    return dict(ngeom=int(m.ngeom), backend=jax.default_backend(),
                device=str(jax.devices()[0].device_kind), cpu_count=os.cpu_count(),
                machine=platform.machine(), load_average=os.getloadavg(), jax=jax.__version__,
                mujoco=mujoco.__version__, results=rows)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--sizes", default="64,128", help="square image sizes, comma-separated")
    parser.add_argument("--batches", default="1,16", help="env batch sizes, comma-separated")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--methods", default=",".join(METHODS),
                        help=f"comma-separated subset of {', '.join(METHODS)}")
    parser.add_argument("--json", help="write the results to this JSON file")
    args = parser.parse_args()
    report = bench([int(s) for s in args.sizes.split(",")],
                   [int(b) for b in args.batches.split(",")], args.repeats,
                   args.methods.split(","))
    print(f"render_bench: {report['ngeom']} geoms, {report['backend']} ({report['device']}), "
          f"load average {report['load_average'][0]:.1f}")
    print(f"{'method':>14} {'size':>5} {'batch':>6} {'ms/call':>9} {'images/s':>9} "
          f"{'cpu ms/img':>10} {'first s':>8}")
    for row in report["results"]:
        print(f"{row['method']:>14} {row['size']:>5} {row['batch']:>6} {row['ms_per_call']:>9.2f} "
              f"{row['images_per_s']:>9.1f} {row['cpu_ms_per_image']:>10.2f} "
              f"{row['first_call_s']:>8.2f}")
    if args.json:
        write_json(args.json, report)


if __name__ == "__main__":
    main()
