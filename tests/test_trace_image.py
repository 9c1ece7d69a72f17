"""The trace image (antialiased polyline through the valid trace points), against a NumPy float64
loop over pixels and segments written from the definition in ``trace_image``'s docstring."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tfdp_jax.trace import trace_image

H, W = 14, 18
BLUE, RED = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])


def drawn_pieces(uv, valid):
    """Segments between consecutive valid points and a dot at each valid point, with trace times."""
    uv, valid = np.asarray(uv, np.float64), np.asarray(valid, bool)
    n = int(valid.sum())
    rank = {t: r for r, t in enumerate(np.flatnonzero(valid))}
    span = max(n - 1, 1)
    pieces = [(uv[t], uv[t], rank[t] / span, rank[t] / span) for t in rank]
    pieces += [(uv[t], uv[t + 1], rank[t] / span, (rank[t] + 1) / span)
               for t in range(len(uv) - 1) if valid[t] and valid[t + 1]]
    return pieces


def closest(pixel, a, b):
    """(distance, s) from pixel to the segment a + s (b - a), s in [0, 1]."""
    e = b - a
    length2 = e @ e
    s = 0.0 if length2 == 0 else min(max((pixel - a) @ e / length2, 0.0), 1.0)
    return math.dist(pixel, a + s * e), s


def image_reference(uv, valid, height, width, thickness, by_time):
    """Returns (rgb float64[H, W, 3], distance to the polyline [H, W], ambiguous colour mask)."""
    pieces = drawn_pieces(uv, valid)
    rgb = np.zeros((height, width, 3))
    distance = np.full((height, width), np.inf)
    ambiguous = np.zeros((height, width), bool)
    for v in range(height):
        for u in range(width):
            if not pieces:
                continue
            hits = [(*closest(np.array([u, v], float), a, b), ta, tb) for a, b, ta, tb in pieces]
            d = min(h[0] for h in hits)
            taus = [ta + s * (tb - ta) for dist, s, ta, tb in hits if dist < d + 1e-4]
            coverage = min(max(thickness / 2 + 1 - d, 0.0), 1.0)
            color = BLUE + taus[0] * (RED - BLUE) if by_time else np.ones(3)
            rgb[v, u] = coverage * color
            distance[v, u] = d
            ambiguous[v, u] = max(taus) - min(taus) > 1e-3
    return rgb, distance, ambiguous


@pytest.fixture(scope="module")
def paint():
    return jax.jit(trace_image, static_argnames=("height", "width", "color_by_time"))


@pytest.fixture(scope="module")
def trace():
    uv = np.array([[2.3, 3.1], [6.8, 4.0], [9.5, 9.7], [40.0, 40.0], [12.2, 2.4], [15.0, 6.5],
                   [13.1, 11.9], [4.4, 12.6], [0.0, 0.0], [0.0, 0.0]], np.float32)
    valid = np.array([1, 1, 1, 0, 1, 1, 1, 1, 0, 0], bool)  # a hole, then an unfilled tail
    return uv, valid


@pytest.mark.parametrize("thickness", [1.0, 2.5])
def test_single_colour_matches_loop_reference(paint, trace, thickness):
    uv, valid = trace
    image = paint(uv, valid, H, W, thickness)
    assert image.shape == (H, W, 3) and image.dtype == jnp.float32
    ref, _, _ = image_reference(uv, valid, H, W, thickness, by_time=False)
    np.testing.assert_allclose(image, ref, atol=1e-4)


def test_colour_by_time_matches_loop_reference(paint, trace):
    uv, valid = trace
    image = np.asarray(paint(uv, valid, H, W, 1.5, color_by_time=True))
    ref, _, ambiguous = image_reference(uv, valid, H, W, 1.5, by_time=True)
    np.testing.assert_allclose(image[~ambiguous], ref[~ambiguous], atol=1e-4)
    # Start and end of the valid trace carry the ramp's two colours.
    np.testing.assert_allclose(image[3, 2], BLUE, atol=0.15)
    np.testing.assert_allclose(image[13, 4], RED, atol=0.15)


def test_every_point_lit_and_far_pixels_dark(paint, trace):
    uv, valid = trace
    thickness = 1.0
    image = np.asarray(paint(uv, valid, H, W, thickness))
    for (u, v), ok in zip(uv, valid):
        if ok and 0 <= u <= W - 1 and 0 <= v <= H - 1:
            assert image[int(round(v)), int(round(u))].max() > 0.5
    _, distance, _ = image_reference(uv, valid, H, W, thickness, by_time=False)
    assert np.all(image[distance > thickness + 1] == 0.0)
    assert image.min() >= 0.0 and image.max() <= 1.0


def test_empty_and_all_invalid_traces_are_black(paint):
    np.testing.assert_array_equal(paint(np.zeros((0, 2), np.float32), np.zeros(0, bool), H, W),
                                  np.zeros((H, W, 3)))
    np.testing.assert_array_equal(paint(np.full((5, 2), 4.0, np.float32), np.zeros(5, bool), H, W),
                                  np.zeros((H, W, 3)))


def test_one_point_is_a_dot(paint):
    image = paint(np.array([[7.0, 5.0]], np.float32), np.ones(1, bool), H, W, 1.0,
                  color_by_time=True)
    np.testing.assert_allclose(image[5, 7], BLUE)  # a one-point trace is at time 0
    assert float(image[5, 8].max()) == pytest.approx(0.5)  # 1 px away: on the 1 px edge ramp
    assert float(image[5, 9].max()) == 0.0


def test_segment_crossing_the_image_from_outside(paint):
    uv = np.array([[-10.0, 6.0], [W + 10.0, 6.0]], np.float32)
    image = paint(uv, np.ones(2, bool), H, W, 1.0)
    np.testing.assert_allclose(image[6, :, 0], np.ones(W))
    assert float(image[8].max()) == 0.0


def test_no_segment_through_an_invalid_point(paint):
    uv = np.array([[2.0, 7.0], [9.0, 1.0], [16.0, 7.0]], np.float32)
    image = paint(uv, np.array([True, False, True]), H, W, 1.0)
    assert float(image[7, 9].max()) == 0.0  # midway between the two valid points
    assert float(image[4, 5].max()) == 0.0  # on the would-be segment to the invalid point
    assert float(image[7, 2, 0]) == 1.0 and float(image[7, 16, 0]) == 1.0


def test_vmap_over_a_batch_of_traces(trace):
    uv, valid = trace
    batch_uv = np.stack([uv, uv[::-1]])
    batch_valid = np.stack([valid, valid[::-1]])
    images = jax.vmap(functools.partial(trace_image, height=H, width=W, thickness=1.0))(
        batch_uv, batch_valid)
    for i in range(2):
        ref, _, _ = image_reference(batch_uv[i], batch_valid[i], H, W, 1.0, by_time=False)
        np.testing.assert_allclose(images[i], ref, atol=1e-4)


def test_bad_inputs_raise_value_errors(trace):
    uv, valid = trace
    with pytest.raises(ValueError, match=r"uv.*\[T, 2\]"):
        trace_image(uv[:, None], valid, H, W)
    with pytest.raises(ValueError, match=r"valid.*\[T\]"):
        trace_image(uv, valid[:2], H, W)
    with pytest.raises(ValueError, match="thickness"):
        trace_image(uv, valid, H, W, thickness=0.0)
    with pytest.raises(ValueError, match=r"color.*\(3,\)"):
        trace_image(uv, valid, H, W, color=(1.0, 0.0))
    with pytest.raises(ValueError, match="height and width"):
        trace_image(uv, valid, H, 0)
