"""The trace views of one frame: the painted trace image and the trace-focused global image.

Both are deterministic functions of the episode up to the current frame (the end-effector
positions p_0..p_t and the global camera), so training renders them open loop from the demo
(``render_episode_views``) and the online runner renders them closed loop from the executed
trace, with the SAME two functions below, so the policy sees identical inputs in both:

    F_t         = Σ_{τ <= t, valid} G_τ             accumulated point by point (``accumulate_field``)
    trace_t     = trace_image(uv_{0..t})             the painted polyline of the projected trace
    focused_t   = focus(I_t^global, F_t)             the paper's Ĩ = I ⊙ N(F), N per ``focus_normalize``

Images leave as uint8 (round to nearest), like every stored image.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from tfdp_jax.trace import Camera, accumulate_field, focus, project, trace_image

REFERENCE_IMAGE_SIZE = 128


@dataclasses.dataclass(frozen=True)
class TraceRendering:
    """How the trace views are rendered (the paper gives no values; these are ours).

    Attributes:
      field_sigma: the Gaussian's standard deviation in pixels AT 128 x 128, scaled linearly
        with the image height (``sigma_pixels``), so that it covers the same part of the scene
        at any resolution. 8 px at 128 px (FWHM ~19 px, ~15 % of the view) is about a cube /
        gripper width when the global camera frames a ~0.8 m workspace: the field lights the
        object being handled around each trace point without washing out the whole image.
      focus_normalize: 'max' (default; F / max F keeps Ĩ in the image's range whatever the trace
        length), 'saturate' or 'none' (the literal product), see ``tfdp_jax.trace.focus``.
      focus_floor: ambient fraction kept away from the trace (0 = the paper's pure product).
      trace_thickness: painted line width in pixels.
      trace_color_by_time: colour the trace blue -> red from its start to its end (False: white).
    """

    field_sigma: float = 8.0
    focus_normalize: str = "max"
    focus_floor: float = 0.0
    trace_thickness: float = 1.0
    trace_color_by_time: bool = False

    def sigma_pixels(self, image_height: int) -> float:
        """σ for an image of ``image_height`` rows: field_sigma · height / 128."""
        return self.field_sigma * image_height / REFERENCE_IMAGE_SIZE


def to_uint8(image: jax.Array) -> jax.Array:
    """float in [0, 1] -> uint8, rounding to nearest."""
    return jnp.round(jnp.clip(image, 0.0, 1.0) * 255.0).astype(jnp.uint8)


def render_views(global_image: jax.Array, field: jax.Array, trace_uv: jax.Array,
                 trace_valid: jax.Array, rendering: TraceRendering) -> tuple[jax.Array, jax.Array]:
    """The trace image and the focused global image of one frame.

    Args:
      global_image: uint8[H, W, 3] the global camera's image of this frame.
      field: float32[H, W] the accumulated field of the trace so far.
      trace_uv: float32[L, 2] projected trace points (a fixed-size buffer).
      trace_valid: bool[L] which buffer entries belong to the trace so far.

    Returns:
      (trace, focused_global): uint8[H, W, 3] each.
    """
    height, width = global_image.shape[:2]
    trace = trace_image(trace_uv, trace_valid, height, width, thickness=rendering.trace_thickness,
                        color_by_time=rendering.trace_color_by_time)
    focused = focus(global_image.astype(jnp.float32) / 255.0, field,
                    normalize=rendering.focus_normalize, floor=rendering.focus_floor)
    return to_uint8(trace), to_uint8(focused)


def add_trace_point(field, trace_uv, trace_valid, count, camera: Camera, ee_pos, sigma):
    """Appends one end-effector position to a fixed-size trace buffer and its field.

    The point is projected into ``camera``; a point behind the camera, or one arriving when the
    buffer (length L) is full, is not added. Returns (field, trace_uv, trace_valid, count).
    """
    uv, _, in_front = project(camera, ee_pos)
    fits = count < trace_uv.shape[0]
    valid = in_front & fits
    slot = jnp.minimum(count, trace_uv.shape[0] - 1)
    field = accumulate_field(field, uv, valid, sigma)
    trace_uv = jnp.where(fits, trace_uv.at[slot].set(uv), trace_uv)
    trace_valid = jnp.where(fits, trace_valid.at[slot].set(valid), trace_valid)
    return field, trace_uv, trace_valid, count + fits.astype(count.dtype)


def render_episode_views(camera: Camera, ee_pos: jax.Array, global_images: jax.Array,
                         rendering: TraceRendering) -> tuple[jax.Array, jax.Array]:
    """Open-loop trace views of every frame of one episode (a ``lax.scan`` over frames).

    Frame t sees the trace p_0..p_t, accumulated exactly as the online runner does.

    Args:
      camera: the episode's global camera (height, width of the images).
      ee_pos: float32[T, 3].
      global_images: uint8[T, H, W, 3].

    Returns:
      (trace, focused_global): uint8[T, H, W, 3] each.
    """
    num_frames = ee_pos.shape[0]
    height, width = global_images.shape[1:3]
    sigma = rendering.sigma_pixels(height)

    def frame(carry, inputs):
        position, image = inputs
        carry = add_trace_point(*carry, camera, position, sigma)
        field, trace_uv, trace_valid, _ = carry
        return carry, render_views(image, field, trace_uv, trace_valid, rendering)

    init = (jnp.zeros((height, width), jnp.float32), jnp.zeros((num_frames, 2), jnp.float32),
            jnp.zeros((num_frames,), bool), jnp.zeros((), jnp.int32))
    _, (trace, focused) = jax.lax.scan(frame, init, (ee_pos, global_images))
    return trace, focused
