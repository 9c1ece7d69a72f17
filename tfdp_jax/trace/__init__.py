"""The paper's contribution: project the end-effector trace into the global camera, paint it,
and render the trace-focused field that multiplies the global image."""

from tfdp_jax.trace.camera import Camera
from tfdp_jax.trace.field import accumulate_field, gaussian_field
from tfdp_jax.trace.focus import focus
from tfdp_jax.trace.project import project
from tfdp_jax.trace.trace_image import trace_image

__all__ = ["Camera", "project", "gaussian_field", "accumulate_field", "focus", "trace_image"]
