"""Schedules, inference timesteps and make_sampler's boundary, against the published formulas."""

import math

import jax
import numpy as np
import pytest

from tfdp_jax.diffusion import (
    DDIMSampler,
    DDPMSampler,
    FlowMatchingSampler,
    NoiseSchedule,
    inference_timesteps,
    linear_schedule,
    make_sampler,
    squared_cosine_schedule,
)


def reference_squared_cosine_betas(num_steps, s=0.008, max_beta=0.999):
    """Nichol & Dhariwal (2021), eq. 17, with betas clipped at max_beta; a plain loop."""
    betas = []
    for k in range(num_steps):
        f_now = math.cos(((k / num_steps) + s) / (1 + s) * math.pi / 2) ** 2
        f_next = math.cos((((k + 1) / num_steps) + s) / (1 + s) * math.pi / 2) ** 2
        betas.append(min(1 - f_next / f_now, max_beta))
    return np.array(betas)


@pytest.mark.parametrize("num_steps", [1, 10, 100])
def test_squared_cosine_matches_formula(num_steps):
    schedule = squared_cosine_schedule(num_steps)
    betas = reference_squared_cosine_betas(num_steps)
    np.testing.assert_allclose(schedule.betas, betas, rtol=1e-6)
    np.testing.assert_allclose(schedule.alphas, 1 - betas, rtol=1e-6)
    abar = 1.0
    for k in range(num_steps):
        abar *= 1 - betas[k]
        np.testing.assert_allclose(schedule.alphas_cumprod[k], abar, rtol=1e-5, atol=1e-9)
    assert schedule.num_steps == num_steps


def test_squared_cosine_caps_last_beta_and_ends_near_pure_noise():
    schedule = squared_cosine_schedule(100)
    assert float(schedule.betas[-1]) == pytest.approx(0.999)
    assert float(np.max(schedule.betas)) <= 0.999 + 1e-7
    assert float(schedule.alphas_cumprod[-1]) < 1e-5
    assert float(schedule.alphas_cumprod[0]) > 0.999
    assert np.all(np.diff(np.asarray(schedule.alphas_cumprod)) < 0)


def test_linear_schedule_scales_ho_endpoints_to_num_steps():
    betas = np.asarray(linear_schedule(100).betas)
    np.testing.assert_allclose(betas[[0, -1]], [1e-3, 0.2], rtol=1e-6)
    np.testing.assert_allclose(np.diff(betas), (0.2 - 1e-3) / 99, rtol=1e-4)
    unscaled = linear_schedule(100, reference_steps=100)
    ho_betas = 1e-4 + (0.02 - 1e-4) * np.arange(100) / 99
    np.testing.assert_allclose(unscaled.betas, ho_betas, rtol=1e-6)
    np.testing.assert_allclose(unscaled.alphas_cumprod, np.cumprod(1 - ho_betas), rtol=1e-5)


def test_schedule_is_a_pytree_usable_under_jit():
    schedule = squared_cosine_schedule(10)
    assert len(jax.tree_util.tree_leaves(schedule)) == 3
    doubled = jax.jit(lambda s: s.alphas_cumprod * 2)(schedule)
    np.testing.assert_allclose(doubled, 2 * np.asarray(schedule.alphas_cumprod))


def test_schedule_rejects_bad_num_steps():
    with pytest.raises(ValueError, match="num_steps"):
        squared_cosine_schedule(0)
    with pytest.raises(ValueError, match="num_steps"):
        linear_schedule(2.5)


@pytest.mark.parametrize(
    "num_train, num_inference, spacing, expected",
    [
        (100, 10, "leading", list(range(90, -1, -10))),
        (100, 10, "trailing", list(range(99, 0, -10))),
        (10, 10, "leading", list(range(9, -1, -1))),
        (10, 10, "trailing", list(range(9, -1, -1))),
        (10, 3, "leading", [6, 3, 0]),
        (10, 3, "trailing", [9, 6, 2]),
    ],
)
def test_inference_timesteps(num_train, num_inference, spacing, expected):
    t, t_prev = inference_timesteps(num_train, num_inference, spacing)
    assert t.dtype == np.int32 and t_prev.dtype == np.int32
    assert t.tolist() == expected
    assert t_prev.tolist() == expected[1:] + [-1]


def test_inference_timesteps_rejects_bad_arguments():
    with pytest.raises(ValueError, match="num_inference_steps"):
        inference_timesteps(10, 11)
    with pytest.raises(ValueError, match="num_inference_steps"):
        inference_timesteps(10, 0)
    with pytest.raises(ValueError, match="spacing"):
        inference_timesteps(10, 5, "middle")


def test_make_sampler_defaults_follow_the_paper():
    ddpm, ddim, flow = (make_sampler(kind) for kind in ("ddpm", "ddim", "flow"))
    assert isinstance(ddpm, DDPMSampler) and isinstance(ddim, DDIMSampler)
    assert isinstance(flow, FlowMatchingSampler)
    assert (ddpm.kind, ddim.kind, flow.kind) == ("ddpm", "ddim", "flow")
    assert (ddpm.num_train_steps, ddpm.num_inference_steps) == (100, 100)
    assert (ddim.num_train_steps, ddim.num_inference_steps, ddim.eta) == (100, 10, 0.0)
    assert ddim.timestep_spacing == "leading"
    assert (flow.num_train_steps, flow.num_inference_steps) == (100, 10)
    assert flow.integrator == "euler" and flow.schedule is None
    np.testing.assert_allclose(ddpm.schedule.betas, reference_squared_cosine_betas(100), rtol=1e-6)
    assert ddpm.clip_sample and ddim.clip_sample and flow.clip_sample


def test_make_sampler_passes_options():
    ddim = make_sampler(
        "ddim", 50, 5, clip_sample=False, eta=0.5, timestep_spacing="trailing",
        beta_schedule="linear",
    )
    assert (ddim.num_train_steps, ddim.num_inference_steps) == (50, 5)
    assert (ddim.eta, ddim.timestep_spacing, ddim.clip_sample) == (0.5, "trailing", False)
    np.testing.assert_allclose(ddim.schedule.betas, linear_schedule(50).betas)
    custom = squared_cosine_schedule(20, max_beta=0.5)
    assert make_sampler("ddpm", 20, beta_schedule=custom).schedule is custom
    assert make_sampler("flow", None, integrator="heun").num_train_steps is None
    assert [make_sampler(kind, unroll=5).unroll for kind in ("ddpm", "ddim", "flow")] == [5, 5, 5]
    assert make_sampler("ddim").unroll == 1


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        (("gan",), {}, "kind"),
        (("ddpm",), {"eta": 1.0}, "eta"),
        (("flow",), {"beta_schedule": "linear"}, "beta_schedule"),
        (("ddim",), {"eta": 2.0}, "eta"),
        (("ddim",), {"timestep_spacing": "middle"}, "spacing"),
        (("ddim", 100, 101), {}, "num_inference_steps"),
        (("ddpm", 0), {}, "num_train_steps"),
        (("ddpm", None), {}, "num_train_steps"),
        (("flow", 100, 0), {}, "num_inference_steps"),
        (("flow",), {"integrator": "rk4"}, "integrator"),
        (("ddpm",), {"beta_schedule": "sigmoid"}, "beta_schedule"),
        (("ddpm", 50), {"beta_schedule": squared_cosine_schedule(20)}, "beta_schedule"),
        (("ddim",), {"unroll": 0}, "unroll"),
        (("flow",), {"unroll": True}, "unroll"),
    ],
)
def test_make_sampler_rejects_bad_arguments(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_sampler(*args, **kwargs)


def test_noise_schedule_type_is_exported():
    assert isinstance(squared_cosine_schedule(3), NoiseSchedule)
