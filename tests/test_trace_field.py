"""The trace-focused field (sum of Gaussians), its online accumulation and the focus product,
against NumPy float64 loops over the paper's equations, pixel by pixel and point by point."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tfdp_jax.trace import accumulate_field, focus, gaussian_field

H, W = 12, 16


def field_reference(uv, valid, height, width, sigma):
    """F(v, u) = Σ_t valid_t exp(-((u - u_t)² + (v - v_t)²) / (2σ²)), in float64 loops."""
    field = np.zeros((height, width))
    for (u_t, v_t), ok in zip(np.asarray(uv, np.float64), np.asarray(valid)):
        if not ok:
            continue
        for v in range(height):
            for u in range(width):
                field[v, u] += math.exp(-((u - u_t) ** 2 + (v - v_t) ** 2) / (2 * sigma**2))
    return field


def focus_reference(image, field, normalize, floor):
    """Ĩ = I · (floor + (1 - floor) N(F)), loop over pixels."""
    image, field = np.asarray(image, np.float64), np.asarray(field, np.float64)
    peak = field.max()
    out = np.zeros_like(image)
    for v in range(image.shape[0]):
        for u in range(image.shape[1]):
            f = field[v, u]
            if normalize == "max":
                f = f / peak if peak > 0 else 0.0
            elif normalize == "saturate":
                f = 1.0 - math.exp(-f)
            out[v, u] = image[v, u] * (floor + (1.0 - floor) * f)
    return out


@pytest.fixture(scope="module")
def field_jit():
    return jax.jit(gaussian_field, static_argnames=("height", "width", "precision"))


@pytest.fixture(scope="module")
def trace():
    rng = np.random.default_rng(1)
    uv = rng.uniform([-3.0, -3.0], [W + 3.0, H + 3.0], size=(9, 2)).astype(np.float32)
    valid = np.array([1, 1, 0, 1, 1, 1, 0, 1, 1], bool)
    return uv, valid


def assert_field_close(field, ref):
    # 1e-5 relative per pixel; values below float32's normal range are compared absolutely.
    np.testing.assert_allclose(np.asarray(field, np.float64), ref, rtol=1e-5, atol=1e-30)


@pytest.mark.parametrize("sigma", [0.3, 2.5, 40.0])
def test_field_matches_loop_reference(field_jit, trace, sigma):
    uv, valid = trace
    field = field_jit(uv, valid, H, W, sigma)
    assert field.shape == (H, W) and field.dtype == jnp.float32
    assert_field_close(field, field_reference(uv, valid, H, W, sigma))


def test_sigma_may_be_traced(trace):
    uv, valid = trace
    field = jax.jit(lambda s: gaussian_field(uv, valid, H, W, s))(2.5)
    assert_field_close(field, field_reference(uv, valid, H, W, 2.5))
    grad = jax.grad(lambda s: gaussian_field(uv, valid, H, W, s).sum())(2.5)
    assert np.isfinite(float(grad)) and float(grad) > 0  # wider Gaussians hold more mass


def test_default_precision_is_accurate_on_cpu(trace):
    uv, valid = trace
    field = gaussian_field(uv, valid, H, W, 2.5, precision=jax.lax.Precision.DEFAULT)
    if jax.default_backend() == "cpu":
        assert_field_close(field, field_reference(uv, valid, H, W, 2.5))


def test_empty_and_all_invalid_traces_give_zero(field_jit):
    np.testing.assert_array_equal(field_jit(np.zeros((0, 2), np.float32), np.zeros(0, bool),
                                            H, W, 2.0), np.zeros((H, W)))
    np.testing.assert_array_equal(field_jit(np.ones((4, 2), np.float32), np.zeros(4, bool),
                                            H, W, 2.0), np.zeros((H, W)))


def test_one_point_on_a_pixel_centre_peaks_at_one(field_jit):
    field = field_jit(np.array([[5.0, 7.0]], np.float32), np.ones(1, bool), H, W, 1.5)
    assert np.unravel_index(int(jnp.argmax(field)), (H, W)) == (7, 5)
    np.testing.assert_allclose(field[7, 5], 1.0, rtol=1e-6)
    np.testing.assert_allclose(field[7, 6], math.exp(-1 / (2 * 1.5**2)), rtol=1e-6)


def test_points_outside_the_image_reach_in_with_their_tails(field_jit):
    uv = np.array([[-4.0, 5.0], [W + 2.0, -3.0]], np.float32)
    field = field_jit(uv, np.ones(2, bool), H, W, 3.0)
    assert_field_close(field, field_reference(uv, [True, True], H, W, 3.0))
    assert float(field[5, 0]) > 0.1


def test_huge_sigma_counts_the_valid_points(field_jit, trace):
    uv, valid = trace
    field = field_jit(uv, valid, H, W, 1e5)
    np.testing.assert_allclose(field, np.full((H, W), valid.sum()), rtol=1e-5)


def test_vmap_over_a_batch_of_traces(trace):
    uv, valid = trace
    batch_uv = np.stack([uv, uv[::-1] + 1.0])
    batch_valid = np.stack([valid, valid[::-1]])
    fields = jax.vmap(functools.partial(gaussian_field, height=H, width=W, sigma=2.0))(
        batch_uv, batch_valid)
    for i in range(2):
        assert_field_close(fields[i], field_reference(batch_uv[i], batch_valid[i], H, W, 2.0))


def test_accumulating_point_by_point_equals_the_whole_field(trace):
    uv, valid = trace

    @jax.jit
    def accumulate(uv, valid):
        step = lambda field, point: (accumulate_field(field, point[0], point[1], 2.0), None)
        field, _ = jax.lax.scan(step, jnp.zeros((H, W)), (uv, valid))
        return field

    field = accumulate(uv, valid)
    assert_field_close(field, field_reference(uv, valid, H, W, 2.0))
    np.testing.assert_allclose(field, gaussian_field(uv, valid, H, W, 2.0), rtol=1e-5, atol=1e-30)


def test_accumulating_an_invalid_point_changes_nothing():
    field = jnp.arange(H * W, dtype=jnp.float32).reshape(H, W)
    np.testing.assert_array_equal(accumulate_field(field, jnp.array([3.0, 4.0]), False, 2.0), field)


@pytest.mark.parametrize("normalize", ["none", "max", "saturate"])
@pytest.mark.parametrize("floor", [0.0, 0.3])
def test_focus_matches_loop_reference(trace, normalize, floor):
    uv, valid = trace
    field = gaussian_field(uv, valid, H, W, 2.0)
    image = np.random.default_rng(2).uniform(size=(H, W, 3)).astype(np.float32)
    out = jax.jit(focus, static_argnames="normalize")(image, field, normalize, floor)
    np.testing.assert_allclose(out, focus_reference(image, field, normalize, floor),
                               rtol=1e-5, atol=1e-7)
    if normalize != "none":
        assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0


@pytest.mark.parametrize("normalize", ["none", "max", "saturate"])
def test_focus_of_an_all_zero_field_is_the_floor(normalize):
    image = np.random.default_rng(3).uniform(size=(H, W, 3)).astype(np.float32)
    out = focus(image, jnp.zeros((H, W)), normalize, floor=0.25)
    np.testing.assert_allclose(out, 0.25 * image, rtol=1e-6)


def test_focus_max_is_differentiable_at_a_zero_field():
    grad = jax.grad(lambda f: focus(jnp.ones((H, W, 3)), f, "max").sum())(jnp.zeros((H, W)))
    assert bool(jnp.isfinite(grad).all())


def test_bad_inputs_raise_value_errors(trace):
    uv, valid = trace
    with pytest.raises(ValueError, match="sigma"):
        gaussian_field(uv, valid, H, W, 0.0)
    with pytest.raises(ValueError, match="sigma"):
        accumulate_field(jnp.zeros((H, W)), uv[0], True, -1.0)
    with pytest.raises(ValueError, match=r"uv.*\[T, 2\]"):
        gaussian_field(uv[:, :1], valid, H, W, 1.0)
    with pytest.raises(ValueError, match=r"valid.*\[T\]"):
        gaussian_field(uv, valid[:3], H, W, 1.0)
    with pytest.raises(ValueError, match=r"uv.*\(2,\)"):
        accumulate_field(jnp.zeros((H, W)), uv, True, 1.0)
    with pytest.raises(ValueError, match=r"field.*\[H, W\]"):
        accumulate_field(jnp.zeros((H, W, 1)), uv[0], True, 1.0)
    with pytest.raises(ValueError, match=r"field.*\[H, W\]"):
        focus(jnp.zeros((H, W, 3)), jnp.zeros((W, H)))
    with pytest.raises(ValueError, match=r"image.*\[H, W, C\]"):
        focus(jnp.zeros((H, W)), jnp.zeros((H, W)))
    with pytest.raises(ValueError, match="normalize"):
        focus(jnp.zeros((H, W, 3)), jnp.zeros((H, W)), "softmax")
