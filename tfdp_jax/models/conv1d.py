"""1-D convolutions, (B, T, C_in) -> (B, T', C_out), computed by XLA's convolution or as matmuls.

``Conv1d`` and ``ConvTranspose1d`` have the parameters of flax's ``nn.Conv`` / ``nn.ConvTranspose``
(``kernel`` (k, C_in, C_out) LeCun-normal, ``bias`` (C_out,) zeros, float32) and their dtype
handling (input, kernel and bias cast to ``dtype`` at the call), so a parameter tree made by
either layer, or by flax's, loads into the others and gives the same outputs; ``impl`` picks how
they compute:

  "xla"     ``lax.conv_general_dilated`` / ``lax.conv_transpose``, as flax's layers call them;
  "matmul"  im2col: the k shifted, zero-padded slices of x side by side on the feature axis,
            (B, T', k C_in), times the kernel reshaped to (k C_in, C_out): one dot (a GEMM over
            B T' rows), which reads the weights once. A 1x1 convolution is a plain dot.

Convolution, stride s, padding (p_lo, p_hi), x zero outside [0, T):

    y[t] = Σ_{j<k} x[s t + j - p_lo] K[j] + b,        T' = (T + p_lo + p_hi - k) // s + 1.

Transposed convolution (flax's ``nn.ConvTranspose``, ``transpose_kernel=False``): the input
dilated by s (s - 1 zeros between its rows, (T - 1) s + 1 rows), padded by (p_lo, p_hi), then
convolved with stride 1:

    y[t] = Σ_{j<k, s | t + j - p_lo} x[(t + j - p_lo) / s] K[j] + b,   T' = (T - 1) s + p_lo + p_hi - k + 2.

The matmul form splits it by output phase r = t mod s (t = s m + r): only the taps
j ≡ p_lo - r (mod s) meet input rows, j = j_r + s i with j_r = (p_lo - r) mod s, and

    y[s m + r] = Σ_i x[m + o_r + i] K[j_r + s i] + b,    o_r = (r + j_r - p_lo) / s,

a stride-1 convolution with the kernel's taps K[j_r::s]; the s phases are interleaved. For the
UNet's upsampling (k 4, s 2, padding (2, 2)): y[2m] = x[m-1] K[0] + x[m] K[2] and
y[2m+1] = x[m] K[1] + x[m+1] K[3], two dots with (2 C_in, C_out) halves of the kernel, no zeros
multiplied.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax.linen.dtypes import promote_dtype
from jax import lax

IMPLS = ("xla", "matmul")
"""The ways a layer computes: XLA's convolution or im2col matmuls (module docstring)."""

_DIMENSIONS = ("NWC", "WIO", "NWC")


def _check_impl(impl: str) -> None:
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")


def shifted_matmul(x: jax.Array, kernel: jax.Array, offset: int, length: int, stride: int) -> jax.Array:
    """``y[:, m] = Σ_i x[:, offset + stride m + i] @ kernel[i]`` for m < ``length``, x zero outside
    its rows: (B, T, C_in), (n, C_in, C_out) -> (B, length, C_out), as one dot of the n slices of
    the zero-padded x concatenated on the feature axis with the kernel as (n C_in, C_out)."""
    taps, c_in, c_out = kernel.shape
    last = offset + stride * (length - 1) + taps - 1  # the last row read
    before, after = max(0, -offset), max(0, last - (x.shape[1] - 1))
    padded = jnp.pad(x, ((0, 0), (before, after), (0, 0)))
    start = offset + before
    columns = [lax.slice_in_dim(padded, start + i, start + i + stride * (length - 1) + 1, stride, axis=1)
               for i in range(taps)]
    return jnp.concatenate(columns, axis=-1) @ kernel.reshape(taps * c_in, c_out)


class _Convolution(nn.Module):
    """The fields and the parameters both layers share."""

    features: int
    kernel_size: int
    strides: int = 1
    padding: tuple[int, int] = (0, 0)
    dtype: jnp.dtype | None = None
    impl: str = "xla"

    def _cast_operands(self, x: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(x, kernel, bias) cast to ``dtype``, the parameters made as flax's layers make them."""
        _check_impl(self.impl)
        kernel = self.param("kernel", nn.initializers.lecun_normal(),
                            (self.kernel_size, x.shape[-1], self.features), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32)
        return promote_dtype(x, kernel, bias, dtype=self.dtype)


class Conv1d(_Convolution):
    """``nn.Conv(features, (kernel_size,), strides, padding=(padding,))``: (B, T, C_in) ->
    (B, (T + p_lo + p_hi - k) // s + 1, features), computed as ``impl`` says."""

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x, kernel, bias = self._cast_operands(x)
        low, high = self.padding
        if self.impl == "xla":
            y = lax.conv_general_dilated(x, kernel, (self.strides,), (self.padding,),
                                         dimension_numbers=_DIMENSIONS)
        else:
            length = (x.shape[1] + low + high - self.kernel_size) // self.strides + 1
            y = shifted_matmul(x, kernel, -low, length, self.strides)
        return y + bias


class ConvTranspose1d(_Convolution):
    """``nn.ConvTranspose(features, (kernel_size,), strides, padding=(padding,))``: (B, T, C_in)
    -> (B, (T - 1) s + p_lo + p_hi - k + 2, features), computed as ``impl`` says (the matmul form
    needs kernel_size >= strides, so that every output phase has a tap)."""

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x, kernel, bias = self._cast_operands(x)
        if self.impl == "xla":
            return lax.conv_transpose(x, kernel, (self.strides,), (self.padding,)) + bias
        s, (low, high) = self.strides, self.padding
        if self.kernel_size < s:
            raise ValueError(f"the matmul form needs kernel_size >= strides, got {self.kernel_size} < {s}")
        length = (x.shape[1] - 1) * s + low + high - self.kernel_size + 2
        rows = -(-length // s)  # per phase; the last phases' surplus rows are cropped
        phases = []
        for r in range(s):
            first = (low - r) % s
            phases.append(shifted_matmul(x, kernel[first::s], (r + first - low) // s, rows, 1))
        y = jnp.stack(phases, axis=2).reshape(x.shape[0], rows * s, self.features)
        return y[:, :length] + bias
