"""Samplers and losses against the closed-form denoiser of a Gaussian mixture.

Every coordinate of the data is an equal mixture of N(-0.5, 0.1^2) and N(0.5, 0.1^2). For a
noisy x = a x0 + s n (n ~ N(0, 1)), within component k (mean m_k) x ~ N(a m_k, D) with
D = a^2 0.1^2 + s^2, so by Gaussian regression, with r_k = x - a m_k and posterior weights
w_k ∝ exp(-r_k^2 / (2 D)):
    E[x0 | x] = sum_k w_k (m_k + a 0.1^2 / D r_k),     E[n | x] = sum_k w_k (s / D) r_k.
DDPM/DDIM: a = sqrt(abar_t), s = sqrt(1 - abar_t), and the exact epsilon is E[n | x].
Flow: a = t, s = 1 - t, and the exact velocity is E[x0 - n | x] = E[x0 | x] - E[n | x]
(equal to (E[x0 | x] - x) / (1 - t) for t < 1, and finite at t = 1).
The schedule's abar comes from the published formula, computed here in NumPy.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tfdp_jax.diffusion import make_sampler

MODE_MEANS = np.array([-0.5, 0.5])
MODE_STD = 0.1
SAMPLE_SHAPE = (4096, 2)
K = 100


def reference_alphas_cumprod(num_steps=K, s=0.008, max_beta=0.999):
    def f(u):
        return math.cos((u + s) / (1 + s) * math.pi / 2) ** 2

    betas = [min(1 - f((k + 1) / num_steps) / f(k / num_steps), max_beta) for k in range(num_steps)]
    return np.cumprod(1 - np.array(betas))


ABAR = reference_alphas_cumprod()


def posterior_means(x, a, s):
    """(E[x0 | x], E[n | x]) for x = a x0 + s n, elementwise; a and s have x's shape."""
    means = jnp.asarray(MODE_MEANS, jnp.float32)
    variance = a**2 * MODE_STD**2 + s**2
    residual = x[..., None] - a[..., None] * means
    weights = jax.nn.softmax(-(residual**2) / (2 * variance[..., None]), axis=-1)
    x0 = jnp.sum(weights * (means + (a * MODE_STD**2 / variance)[..., None] * residual), axis=-1)
    noise = jnp.sum(weights * (s / variance)[..., None] * residual, axis=-1)
    return x0, noise


def exact_epsilon(x, t):
    abar = jnp.broadcast_to(jnp.asarray(ABAR, jnp.float32)[t][:, None], x.shape)
    return posterior_means(x, jnp.sqrt(abar), jnp.sqrt(1 - abar))[1]


def exact_velocity(x, t):
    t = jnp.broadcast_to(t[:, None], x.shape)
    x0, noise = posterior_means(x, t, 1 - t)
    return x0 - noise


def denoiser_for(sampler):
    return exact_velocity if sampler.kind == "flow" else exact_epsilon


def time_reversed(denoise_fn, kind):
    """The exact denoiser of the opposite time convention (schedule read backwards; t = 0 data)."""
    if kind == "flow":
        return lambda x, t: -denoise_fn(x, 1 - t)
    return lambda x, t: denoise_fn(x, K - 1 - t)


def mixture_data(rng, shape):
    mode_key, noise_key = jax.random.split(rng)
    modes = jax.random.bernoulli(mode_key, 0.5, shape)
    return jnp.where(modes, 0.5, -0.5) + MODE_STD * jax.random.normal(noise_key, shape)


def assert_matches_mixture(samples):
    x = np.asarray(samples).ravel()
    upper = x > 0
    assert 0.4 <= upper.mean() <= 0.6, f"mode split {upper.mean():.3f}"
    for in_mode, mean in ((~upper, -0.5), (upper, 0.5)):
        assert abs(x[in_mode].mean() - mean) < 0.05, f"mode mean {x[in_mode].mean():.3f}"
        assert MODE_STD / 2 < x[in_mode].std() < MODE_STD * 2, f"mode std {x[in_mode].std():.3f}"


def ks_statistic(a, b):
    """Two-sample Kolmogorov-Smirnov statistic sup |F_a - F_b|."""
    a, b = np.sort(np.ravel(a)), np.sort(np.ravel(b))
    grid = np.concatenate([a, b])
    cdf_a = np.searchsorted(a, grid, "right") / a.size
    cdf_b = np.searchsorted(b, grid, "right") / b.size
    return np.max(np.abs(cdf_a - cdf_b))


def draw(sampler, seed, shape=SAMPLE_SHAPE):
    sample = jax.jit(lambda rng: sampler.sample(denoiser_for(sampler), rng, shape))
    return sample(jax.random.key(seed))


SAMPLERS = {
    "ddpm": dict(kind="ddpm"),
    "ddim_leading": dict(kind="ddim"),
    "ddim_trailing": dict(kind="ddim", timestep_spacing="trailing"),
    "ddim_eta_half": dict(kind="ddim", eta=0.5),
    "flow_euler": dict(kind="flow"),
    "flow_heun": dict(kind="flow", integrator="heun"),
    # several steps per loop iteration (all 10: straight-line code): the same sampler
    "ddim_unrolled": dict(kind="ddim", unroll=10),
    "flow_heun_unrolled": dict(kind="flow", integrator="heun", unroll=10),
}


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_exact_denoiser_samples_the_mixture(name):
    options = dict(SAMPLERS[name])
    sampler = make_sampler(options.pop("kind"), **options)
    samples = draw(sampler, seed=1)
    assert samples.shape == SAMPLE_SHAPE and samples.dtype == jnp.float32
    assert_matches_mixture(samples)


def test_ddim_with_eta_one_and_all_steps_matches_ddpm_in_distribution():
    ddpm = draw(make_sampler("ddpm"), seed=2)
    ddim = draw(make_sampler("ddim", num_inference_steps=K, eta=1.0), seed=3)
    assert_matches_mixture(ddim)
    # Critical value of the two-sample KS test at level 0.001 for 8192 + 8192 samples: ~0.030.
    assert ks_statistic(ddpm, ddim) < 0.035
    assert abs(np.mean(ddpm > 0) - np.mean(ddim > 0)) < 0.03


@pytest.mark.parametrize("kind, unroll", [("ddpm", 1), ("ddim", 1), ("flow", 1), ("ddpm", 3), ("ddim", 10),
                                          ("flow", 10)])
def test_point_mass_data_is_recovered_exactly(kind, unroll):
    """For data x0 = c the exact denoiser is linear in x_t, and every sampler must land on c."""
    c = 0.3
    abar = jnp.asarray(ABAR, jnp.float32)
    if kind == "flow":
        denoise_fn = lambda x, t: (c - x) / (1 - t[:, None])
    else:
        denoise_fn = lambda x, t: (x - jnp.sqrt(abar[t, None]) * c) / jnp.sqrt(1 - abar[t, None])
    sampler = make_sampler(kind, clip_sample=False, unroll=unroll)
    x = jax.jit(lambda rng: sampler.sample(denoise_fn, rng, (16, 3)))(jax.random.key(5))
    np.testing.assert_allclose(x, c, atol=1e-4)


@pytest.mark.parametrize("kind", ["ddpm", "ddim", "flow"])
def test_exact_denoiser_loss_is_well_below_a_zero_predictor(kind):
    """The loss ranks the sampler's exact denoiser far above a zero or time-reversed predictor.

    Its loss is not 0: near t = 0 (flow) or abar_t = 1 (ddpm), x_t says little about the target,
    so the flow loss keeps about half of the zero predictor's.
    """
    sampler = make_sampler(kind)
    x0 = mixture_data(jax.random.key(6), SAMPLE_SHAPE)
    exact = denoiser_for(sampler)
    denoisers = (exact, lambda x, t: jnp.zeros_like(x), time_reversed(exact, kind))
    exact_loss, zero_loss, reversed_loss = (
        float(sampler.loss(f, jax.random.key(7), x0)) for f in denoisers
    )
    # A zero predictor scores E[eps^2] = 1 (ddpm, ddim) or E[(x0 - n)^2] = 1.26 (flow).
    np.testing.assert_allclose(zero_loss, 1.26 if kind == "flow" else 1.0, rtol=0.05)
    assert exact_loss < 0.6 * zero_loss
    assert exact_loss < 0.5 * reversed_loss


@pytest.mark.parametrize("kind", ["ddpm", "ddim"])
def test_epsilon_loss_uses_the_forward_convention(kind):
    """For x0 = c the noise is recoverable, eps = (x_t - sqrt(abar_t) c) / sqrt(1 - abar_t)."""
    c = -0.4
    abar = jnp.asarray(ABAR, jnp.float32)
    seen = []

    def denoise_fn(x, t):
        seen.append((t.shape, t.dtype))
        a, s = jnp.sqrt(abar[t])[:, None, None], jnp.sqrt(1 - abar[t])[:, None, None]
        return (x - a * c) / s

    x0 = jnp.full((256, 4, 2), c)
    per_example = make_sampler(kind).loss_per_example(denoise_fn, jax.random.key(8), x0)
    assert per_example.shape == (256,)
    assert seen == [((256,), jnp.int32)]
    np.testing.assert_allclose(per_example, 0.0, atol=1e-8)


@pytest.mark.parametrize("num_train_steps", [10, None])
def test_flow_loss_uses_the_forward_convention(num_train_steps):
    """For x0 = c, v = c - n with n = (x_t - t c) / (1 - t): zero loss, t on the grid k / K."""
    c = 0.2
    seen = []

    def denoise_fn(x, t):
        seen.append((t.shape, t.dtype))
        velocity = (c - x) / (1 - t[:, None])
        if num_train_steps is None:
            return velocity
        on_grid = jnp.abs(t * num_train_steps - jnp.round(t * num_train_steps)) < 1e-4
        return jnp.where(on_grid[:, None], velocity, 1e3)

    x0 = jnp.full((512, 3), c)
    sampler = make_sampler("flow", num_train_steps)
    per_example = sampler.loss_per_example(denoise_fn, jax.random.key(9), x0)
    assert per_example.shape == (512,)
    assert seen == [((512,), jnp.float32)]
    np.testing.assert_allclose(per_example, 0.0, atol=1e-6)


@pytest.mark.parametrize("kind", ["ddpm", "ddim", "flow"])
def test_sample_jits_with_the_sampler_as_argument_and_vmaps_over_keys(kind):
    sampler = make_sampler(kind, num_train_steps=20, num_inference_steps=5)
    denoise_fn = lambda x, t: 0.5 * x
    sample = jax.jit(lambda s, rng: s.sample(denoise_fn, rng, (8, 3)))
    keys = jax.random.split(jax.random.key(10), 4)
    batched = jax.jit(jax.vmap(lambda rng: sampler.sample(denoise_fn, rng, (8, 3))))(keys)
    assert batched.shape == (4, 8, 3)
    for i in range(4):
        np.testing.assert_allclose(batched[i], sample(sampler, keys[i]), atol=1e-5)
    assert not np.allclose(batched[0], batched[1])


@pytest.mark.parametrize("kind", ["ddpm", "ddim", "flow"])
def test_loss_is_differentiable_under_jit_and_vmap(kind):
    sampler = make_sampler(kind)
    x0 = mixture_data(jax.random.key(11), (32, 4))
    loss = lambda w, rng: sampler.loss(lambda x, t: w * x, rng, x0)
    grad = jax.jit(jax.grad(loss))(jnp.float32(0.5), jax.random.key(12))
    assert np.isfinite(grad) and grad != 0
    keys = jax.random.split(jax.random.key(13), 3)
    losses = jax.vmap(loss, in_axes=(None, 0))(jnp.float32(0.5), keys)
    assert losses.shape == (3,) and np.all(np.isfinite(losses))


@pytest.mark.parametrize("kind", ["ddpm", "ddim", "flow"])
def test_bad_shapes_raise_value_error(kind):
    sampler = make_sampler(kind)
    zero = lambda x, t: jnp.zeros_like(x)
    with pytest.raises(ValueError, match="shape"):
        sampler.sample(zero, jax.random.key(0), ())
    with pytest.raises(ValueError, match="shape"):
        sampler.sample(zero, jax.random.key(0), (4, 0))
    with pytest.raises(ValueError, match="x0"):
        sampler.loss(zero, jax.random.key(0), jnp.float32(1.0))
    with pytest.raises(ValueError, match="x0"):
        sampler.loss(zero, jax.random.key(0), jnp.ones((4, 2), jnp.int32))
