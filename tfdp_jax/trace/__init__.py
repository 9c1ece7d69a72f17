"""The paper's contribution: project the end-effector trace into the global camera, paint it,
and render the trace-focused field that multiplies the global image."""

from tfdp_jax.trace.camera import Camera
from tfdp_jax.trace.project import project

__all__ = ["Camera", "project"]
