"""EMA and schedule formulas, exact resume, the NaN stop, learning, and 2 devices == 1 device."""

import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax.flatten_util import ravel_pytree

from tfdp_jax.data import load_dataset
from tfdp_jax.data.synthetic import write_synthetic_dataset
from tfdp_jax.policy import SMOKE, Policy
from tfdp_jax.policy.policy import initial_params
from tfdp_jax.training import (Hyperparameters, NonFiniteLossError, TrainConfig, checkpoint_manager,
                               create_train_state, ema_decay, learning_rate_schedule,
                               load_trained_policy, make_train_step, replicate, train)
from tfdp_jax.training.state import initial_state

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
POLICY = dataclasses.replace(SMOKE, variant="dp")
SHORT_RUN = TrainConfig(batch_size=8, num_steps=6, warmup_steps=2, learning_rate=1e-3,
                        checkpoint_every=3, log_every=1, seed=7)


def _ema_reference(n, power=0.75):
    k = max(n - 1, 0)
    return 0.0 if k == 0 else min(1 - (1 + k) ** -power, 0.9999)


def _learning_rate_reference(step, peak, warmup, total):
    if step < warmup:
        return peak * step / warmup
    return 0.5 * peak * (1 + math.cos(math.pi * min((step - warmup) / max(total - warmup, 1), 1)))


@pytest.mark.parametrize("as_arrays", [False, True])
def test_ema_decay_is_diffusion_policys_warmup(as_arrays):
    config = TrainConfig()
    numbers = Hyperparameters.of(config) if as_arrays else config
    for n in (0, 1, 2, 3, 50, 10_000, 10_000_000):
        assert float(ema_decay(jnp.int32(n), numbers)) == pytest.approx(_ema_reference(n), rel=1e-6, abs=1e-7)


@pytest.mark.parametrize("as_arrays", [False, True])
def test_learning_rate_warms_up_linearly_then_decays_by_cosine(as_arrays):
    config = TrainConfig(warmup_steps=500, num_steps=10_500)
    schedule = learning_rate_schedule(Hyperparameters.of(config) if as_arrays else config)
    for step in (0, 250, 500, 3000, 5500, 10_500, 12_000):
        expected = _learning_rate_reference(step, 1e-4, 500, 10_500)
        assert float(schedule(step)) == pytest.approx(expected, rel=1e-5, abs=1e-12)
    no_warmup = learning_rate_schedule(TrainConfig(warmup_steps=0, num_steps=100, learning_rate=1.0))
    assert float(no_warmup(0)) == pytest.approx(1.0) and float(no_warmup(100)) == pytest.approx(0.0, abs=1e-7)


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    return write_synthetic_dataset(str(tmp_path_factory.mktemp("data")), (8, 6), 32, seed=1)


@pytest.fixture(scope="module")
def dataset(dataset_dir):
    return load_dataset(dataset_dir, POLICY.rendering)


class _Stop(Exception):
    pass


def _stop_at(step):
    def progress(record):
        if record["step"] == step:
            raise _Stop
    return progress


@pytest.fixture(scope="module")
def uninterrupted(dataset, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("run_a"))
    _, state, history = train(POLICY, dataset, out, SHORT_RUN)
    return out, state, history


def test_runs_that_differ_in_their_seed_share_one_compiled_initialisation(dataset):
    """The seed reaches the compiled initialisation as an argument: another seed (and other
    optimiser settings, another sampler) give the same programs, the persistent cache's keys, and
    still other parameters; the run's key is the second half of the seed's split."""
    policy = Policy.for_dataset(POLICY, dataset)
    ddim = Policy.for_dataset(dataclasses.replace(POLICY, sampler="ddim", num_inference_steps=2), dataset)
    configs = [SHORT_RUN, dataclasses.replace(SHORT_RUN, seed=0, learning_rate=3e-3, num_steps=800)]
    key = jax.random.PRNGKey(0)
    inits = [initial_params.lower(p.config, p.action_dim, key).as_text() for p in (policy, ddim)]
    assert inits[0] == inits[1]
    params = policy.init(key)
    states = [initial_state.lower(params, key, c).as_text() for c in configs]
    assert states[0] == states[1]
    seed_7, seed_0 = (create_train_state(policy, c) for c in configs)
    for state, seed in ((seed_7, 7), (seed_0, 0)):
        np.testing.assert_array_equal(state.rng, jax.random.split(jax.random.PRNGKey(seed))[1])
        assert int(state.step) == 0
        for p, ema in zip(jax.tree.leaves(state.params), jax.tree.leaves(state.ema_params)):
            np.testing.assert_array_equal(p, ema)
    flat_7, flat_0 = (np.asarray(ravel_pytree(state.params)[0]) for state in (seed_7, seed_0))
    assert flat_7.shape == flat_0.shape and np.mean(np.isclose(flat_7, flat_0)) < 0.5


def test_one_compiled_step_follows_the_learning_rate_and_ema_it_is_given(dataset):
    """The optimiser's and the EMA's numbers are an argument of the step: configurations that
    differ only in them run the same compiled step (one program for a learning-rate or epoch
    sweep), which reports the schedule's learning rate and the EMA decay of the numbers
    it is given at the state's step; a zero learning rate leaves the parameters where they are."""
    policy = Policy.for_dataset(POLICY, dataset)
    devices = jax.local_devices()[:1]
    other = dataclasses.replace(SHORT_RUN, learning_rate=3e-3, warmup_steps=0, num_steps=800,
                                ema_power=0.5, weight_decay=0.0, seed=0)
    step = make_train_step(policy.config, policy.action_dim, SHORT_RUN.batch_size, devices)
    data, normalizer = replicate(dataset, devices), replicate(policy.normalizer, devices)
    start = create_train_state(policy, SHORT_RUN)  # as after 5 updates: the step and AdamW's count
    start = start.replace(step=jnp.int32(5), opt_state=optax.tree.set(start.opt_state, count=jnp.int32(5)))
    for config in (SHORT_RUN, other, dataclasses.replace(other, learning_rate=0.0)):
        state, metrics = step(replicate(start, devices), data, normalizer,
                              replicate(Hyperparameters.of(config), devices))
        expected_lr = _learning_rate_reference(5, config.learning_rate, config.warmup_steps, config.num_steps)
        assert float(metrics["learning_rate"][0]) == pytest.approx(expected_lr, rel=1e-5, abs=1e-12)
        assert float(metrics["ema_decay"][0]) == pytest.approx(_ema_reference(5, config.ema_power), rel=1e-6)
        assert int(state.step[0]) == 6
        params = jax.tree.map(lambda x: x[0], state.params)
        after, before = (np.asarray(ravel_pytree(p)[0]) for p in (params, start.params))
        moved = np.mean(after != before)
        assert moved > 0.5 if config.learning_rate > 0 else moved == 0, (config, moved)


def test_stop_and_resume_gives_the_uninterrupted_losses(dataset, uninterrupted, tmp_path):
    _, state_a, history_a = uninterrupted
    out = str(tmp_path / "run_b")
    starts = []  # the step of the state each call's on_start saw

    def on_start(policy, state):
        starts.append(int(state.step))

    with pytest.raises(_Stop):
        train(POLICY, dataset, out, SHORT_RUN, progress=_stop_at(3), on_start=on_start)
    assert checkpoint_manager(out, SHORT_RUN).latest_step() == 3
    _, state_b, history_b = train(POLICY, dataset, out, SHORT_RUN, resume=True, on_start=on_start)
    _, _, nothing_left = train(POLICY, dataset, out, SHORT_RUN, resume=True, on_start=on_start)
    assert starts == [0, 3] and len(nothing_left["step"]) == 0  # none for a finished run
    np.testing.assert_array_equal(history_b["step"], [4, 5, 6])
    np.testing.assert_allclose(history_b["loss"], history_a["loss"][3:], rtol=1e-6)
    for a, b in zip(jax.tree.leaves(state_a.ema_params), jax.tree.leaves(state_b.ema_params)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    assert history_a["loss"].shape == (6,) and np.all(np.isfinite(history_a["loss"]))

    # A NaN in the data: the run stops naming the step and keeps the last good checkpoint.
    broken = str(tmp_path / "run_c")
    shutil.copytree(out, broken)
    shutil.rmtree(os.path.join(broken, "checkpoints", "6"))
    nan_data = dataset.replace(action=jnp.full_like(dataset.action, jnp.nan))
    with pytest.raises(NonFiniteLossError, match="step 4; .* last good checkpoint is step 3") as error:
        train(POLICY, nan_data, broken, SHORT_RUN, resume=True)
    assert error.value.step == 4
    assert checkpoint_manager(broken, SHORT_RUN).latest_step() == 3
    policy, ema_params, step = load_trained_policy(broken)
    assert step == 3 and policy.config.variant == "dp"
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(ema_params))


def test_snapshots_see_the_state_of_their_step_and_leave_training_unchanged(dataset, uninterrupted,
                                                                            tmp_path):
    """A snapshot at step 3 receives the state the uninterrupted run checkpointed at step 3, and
    the losses are the uninterrupted run's: the callback observes, it does not perturb."""
    out_a, _, history_a = uninterrupted
    seen = {}

    def on_snapshot(step, policy, state):
        seen[step] = (int(state.step), jax.device_get(state.ema_params))

    _, _, history = train(POLICY, dataset, str(tmp_path / "run"), SHORT_RUN,
                          snapshot_steps={2, 3}, on_snapshot=on_snapshot)
    assert sorted(seen) == [2, 3] and [seen[s][0] for s in (2, 3)] == [2, 3]
    np.testing.assert_allclose(history["loss"], history_a["loss"], rtol=1e-6)
    _, ema_at_3, step = load_trained_policy(out_a, step=3)
    assert step == 3
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7), seen[3][1], ema_at_3)


def test_ctrl_c_inside_a_snapshot_still_checkpoints_its_step(dataset, tmp_path):
    def interrupt(step, policy, state):
        raise KeyboardInterrupt

    out = str(tmp_path / "run")
    with pytest.raises(KeyboardInterrupt):
        train(POLICY, dataset, out, SHORT_RUN, snapshot_steps={3}, on_snapshot=interrupt)
    assert checkpoint_manager(out, SHORT_RUN).latest_step() == 3


def test_epochs_set_the_number_of_steps_from_the_frames():
    config = TrainConfig(batch_size=4, epochs=2.5)
    assert config.for_frames(14).num_steps == 9  # ceil(2.5 * 14 / 4) = ceil(8.75)
    assert TrainConfig(batch_size=4, num_steps=11).for_frames(14).num_steps == 11  # no epochs: as set
    with pytest.raises(ValueError, match="epochs must be > 0"):
        TrainConfig(epochs=0)


def test_training_drives_the_loss_down_eightfold(dataset, tmp_path):
    """DDPM's epsilon loss on 14 frames: ~1.2 at initialisation, ~0.1 after 800 steps.

    (After 500 steps it was 0.2 to 0.3 depending on the seed, too close to a 5x bound.)
    """
    config = TrainConfig(batch_size=8, num_steps=800, warmup_steps=10, learning_rate=3e-3,
                         checkpoint_every=800, log_every=100, seed=0)
    _, _, history = train(POLICY, dataset, str(tmp_path), config)
    first, last = history["loss"][:10].mean(), history["loss"][-50:].mean()
    assert last * 8 <= first, (first, last)


_TWO_DEVICES = textwrap.dedent("""
    import dataclasses, json, sys
    import jax
    import numpy as np
    from tfdp_jax.data import load_dataset
    from tfdp_jax.policy import SMOKE
    from tfdp_jax.training import TrainConfig, train
    assert jax.device_count() == 2, jax.devices()
    data, out = sys.argv[1], sys.argv[2]
    policy = dataclasses.replace(SMOKE, variant="dp")
    dataset = load_dataset(data, policy.rendering)
    config = TrainConfig(**json.loads(sys.argv[3]))
    _, state, history = train(policy, dataset, out, config, devices=jax.devices())
    print("CURVE" + json.dumps(history["loss"].tolist()))
    squares = lambda tree: [float((np.asarray(x, np.float64) ** 2).sum()) for x in jax.tree.leaves(tree)]
    print("STATE" + json.dumps({"params": squares(state.params), "ema_params": squares(state.ema_params)}))
""")


def _squares(tree) -> np.ndarray:
    """Each leaf's sum of squares, in float64: a fingerprint of a parameter tree."""
    return np.array([(np.asarray(x, np.float64) ** 2).sum() for x in jax.tree.leaves(tree)])


def test_two_devices_reproduce_one_device(dataset_dir, uninterrupted, tmp_path):
    """The same losses at every step, and the same parameters and EMA parameters after the last
    (each leaf's sum of squares). The 2-device run compiles unoptimised (LLVM -O0): its 6 steps
    take no time, its compilation about 60 % of the optimised one's; the code's float rounding
    may differ, within the bound."""
    flags = "--xla_force_host_platform_device_count=2 --xla_backend_optimization_level=0"
    env = dict(os.environ, XLA_FLAGS=flags,
               PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""),
               JAX_COMPILATION_CACHE_DIR=os.path.join(REPO, ".jax_cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1")
    result = subprocess.run(
        [sys.executable, "-c", _TWO_DEVICES, dataset_dir, str(tmp_path),
         json.dumps(dataclasses.asdict(SHORT_RUN))],
        env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    lines = {line[:5]: line[5:] for line in result.stdout.splitlines() if line[:5] in ("CURVE", "STATE")}
    two = np.array(json.loads(lines["CURVE"]))
    one = uninterrupted[2]["loss"]  # the same run (seed, global batch, data) on one device
    assert two.shape == one.shape == (6,)
    np.testing.assert_allclose(two, one, rtol=1e-4)
    state = json.loads(lines["STATE"])
    for name in ("params", "ema_params"):
        expected = _squares(getattr(uninterrupted[1], name))
        np.testing.assert_allclose(state[name], expected, rtol=1e-4, err_msg=name)
