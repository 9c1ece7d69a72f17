"""The trace image: the projected end-effector trace painted as an antialiased polyline."""

from __future__ import annotations

import jax.numpy as jnp

from tfdp_jax.trace.checks import check_image_size, check_positive, check_shape, check_trace

COORD_LIMIT = 1e4
"""Trace coordinates are clamped to ±COORD_LIMIT px so float32 distances stay finite."""


def _segments(uv: jnp.ndarray, valid: jnp.ndarray):
    """Segment t runs from point t to point t+1 when both are valid, else it is the dot at point t.

    Returns the start points p [T, 2], directions e = q - p [T, 2] and the trace times at both
    ends [T] (rank among valid points / (n_valid - 1): 0 at the first valid point, 1 at the last).
    Segment t is drawn when point t is valid.
    """
    next_valid = jnp.concatenate([valid[1:], jnp.zeros((1,), bool)])
    next_uv = jnp.concatenate([uv[1:], uv[-1:]])
    q = jnp.where((valid & next_valid)[:, None], next_uv, uv)
    rank = jnp.cumsum(valid) - 1
    span = jnp.maximum(jnp.sum(valid) - 1, 1).astype(jnp.float32)
    time_p = rank.astype(jnp.float32) / span
    time_q = jnp.where(valid & next_valid, rank + 1, rank).astype(jnp.float32) / span
    return uv, q - uv, time_p, time_q


def _closest_on_segment(x, y, p, e):
    """The s in [0, 1] of the point p + s·e closest to pixel (x, y), and its squared distance.

    Written per coordinate (no trailing axis of 2) so that XLA fuses the whole T·H·W evaluation
    into the reduction that consumes it.
    """
    dx, dy = x - p[..., 0], y - p[..., 1]
    ex, ey = e[..., 0], e[..., 1]
    length2 = ex * ex + ey * ey
    s = jnp.clip((dx * ex + dy * ey) / jnp.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    rx, ry = dx - s * ex, dy - s * ey
    return s, rx * rx + ry * ry


def trace_image(uv, valid, height: int, width: int, thickness=1.0,
                color=(1.0, 1.0, 1.0), color_by_time: bool = False,
                start_color=(0.0, 0.0, 1.0), end_color=(1.0, 0.0, 0.0)) -> jnp.ndarray:
    """Paints the trace on a black image: consecutive valid points joined by line segments.

    A fixed-size trace buffer is supported: invalid points (unfilled slots, points behind the
    camera) are skipped, a segment is drawn only between two consecutive valid points, and a
    valid point with no valid successor is drawn as a dot. For each pixel centre x, with d the
    distance to the nearest drawn segment, the coverage is the antialiased line profile

        c(x) = clip(thickness / 2 + 1 - d, 0, 1)

    (full inside the line's half-width, a 1 px linear edge), so every valid trace point inside
    the image lights its nearest pixel (d <= √2/2), and pixels farther than thickness / 2 + 1 px
    from the polyline are 0. The pixel's value is c(x) · colour, where colour is ``color``
    (default white, so that channel 0 is the coverage itself), or with ``color_by_time`` the
    linear ramp start_color + τ (end_color - start_color) (default blue -> red), τ in [0, 1]
    the trace time of the nearest point on the polyline (0 at the first valid point, 1 at the
    last, linear along each segment). To paint the trace onto an image I (as the paper does),
    blend with the white coverage c = trace_image(...)[..., :1]: I · (1 - c) + c · colour.

    Cost: T·H·W point-segment distances (about 15 flops each), consumed by one argmin over the
    T segments that XLA fuses with them, so memory stays O(H·W + T) (0.3 MB of temporaries for
    T = 600 at 128 x 128; timings in ``benchmarks/RESULTS.md``). Not meant to be differentiated.

    Args:
      uv: float[T, 2] trace points (u = column, v = row; pixel centres at integers).
      valid: bool[T].
      height, width: the image's shape (static ints).
      thickness: line width in pixels, > 0.
      color: float[3] in [0, 1], the colour of the whole trace.
      color_by_time: colour by time instead (static bool).
      start_color, end_color: float[3] in [0, 1], the ramp's ends.

    Returns:
      float32[H, W, 3] in [0, 1].
    """
    check_image_size(height, width)
    uv = jnp.clip(jnp.asarray(uv, jnp.float32), -COORD_LIMIT, COORD_LIMIT)
    valid = jnp.asarray(valid, bool)
    check_trace(uv, valid)
    colors = [jnp.asarray(c, jnp.float32) for c in (color, start_color, end_color)]
    for name, c in zip(("color", "start_color", "end_color"), colors):
        check_shape(name, c, (3,))
    check_positive("thickness", thickness)
    if uv.shape[0] == 0:
        return jnp.zeros((height, width, 3), jnp.float32)

    p, e, time_p, time_q = _segments(uv, valid)
    rows = jnp.arange(height, dtype=jnp.float32)[:, None]  # v of each pixel centre, [H, 1]
    cols = jnp.arange(width, dtype=jnp.float32)[None, :]  # u, [1, W]

    _, dist2 = _closest_on_segment(cols[..., None], rows[..., None], p, e)  # [H, W, T]
    nearest = jnp.argmin(jnp.where(valid, dist2, jnp.inf), axis=-1)  # [H, W]

    s, nearest_dist2 = _closest_on_segment(cols, rows, p[nearest], e[nearest])
    any_drawn = jnp.any(valid)
    coverage = jnp.where(any_drawn, jnp.clip(thickness / 2 + 1 - jnp.sqrt(nearest_dist2), 0, 1), 0)
    if color_by_time:
        tau = time_p[nearest] + s * (time_q[nearest] - time_p[nearest])
        rgb = colors[1] + tau[..., None] * (colors[2] - colors[1])
    else:
        rgb = jnp.broadcast_to(colors[0], (height, width, 3))
    return coverage[..., None] * rgb
