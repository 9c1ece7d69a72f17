"""Closed-loop evaluation: one compiled call, seeds independent of their batch, the scripted expert
succeeding through the same loop, results.json consistent with the per-seed outcomes, figures.

References: the sim's own success logic (the expert), single-seed rollouts, hand-built outcomes,
and a NumPy pinhole projection for the video's trace panel.
"""

import copy
import dataclasses
import errno
import json
import os
import re
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from experiments.cli import parse_seeds
from experiments.evaluate import summary_line, with_action_steps, with_sampler
from tfdp_jax.eval import (Rollouts, compile_evaluation, episode_keys, failure_of,
                           plot_trajectories, summary, trace_view_frames, write_video)
from tfdp_jax.policy import PAPER, SMOKE, Normalizer, Policy, Runner
from tfdp_jax.sim import MAX_EVENTS, make_env
from tfdp_jax.sim import expert as expert_lib
from tfdp_jax.trace import Camera

SHORT_STEPS = 8  # two re-plans of the smoke policy's 4-action chunks
# A control step of one 20 ms physics step: the loop does the same with the env, and XLA compiles
# one ``mjx.step`` where the default 0.1 s control step unrolls five.
ONE_SUBSTEP = 0.02
LOW, HIGH = np.array([0.35, -0.15, 0.05, 0.0], np.float32), np.array([0.65, 0.15, 0.3, 1.0], np.float32)


@pytest.fixture(scope="module")
def short_env():
    return make_env("keyboard", image_size=SMOKE.image_size, max_steps=SHORT_STEPS, control_dt=ONE_SUBSTEP)


@pytest.fixture(scope="module")
def runner():
    normalizer = Normalizer(action_low=LOW, action_high=HIGH, ee_pos_low=LOW[:3], ee_pos_high=HIGH[:3])
    policy = Policy(normalizer=normalizer, config=SMOKE, action_dim=4)
    return Runner(policy, policy.init(jax.random.PRNGKey(0)))


BLOWN_SEED = 17  # the seed whose scene explodes in ``exploding_env``


@pytest.fixture(scope="module")
def exploding_env(short_env):
    """``short_env`` whose reset for BLOWN_SEED's key starts every joint velocity at 1e30 (a model
    or scene that explodes); every other seed's reset is ``short_env``'s."""
    blown_key = episode_keys(jnp.array([BLOWN_SEED], jnp.int32), 0)[0][0]
    exploding = copy.copy(short_env)

    def reset(rng):
        state = short_env.reset(rng)
        qvel = jnp.where(jnp.all(rng == blown_key), 1e30, state.data.qvel)
        return state.replace(data=state.data.replace(qvel=qvel))

    exploding.reset = reset
    return exploding


@pytest.fixture(scope="module")
def pair(exploding_env, runner):
    """The smoke policy's rollouts of seeds (3, 11) in one compiled call, vmapped in lockstep; the
    same compiled call serves the blown-up seed's test."""
    evaluation = compile_evaluation(exploding_env, runner, 2, over_seeds="vmap")
    return evaluation, evaluation(runner, [3, 11], sampler_rng_seed=5)


def _cond_branches_with(jaxpr, primitive: str) -> int:
    """How many ``cond`` equations (anywhere in ``jaxpr``) have a branch that uses ``primitive``."""
    def uses(j):
        return any(e.primitive.name == primitive or any(uses(s) for s in _subjaxprs(e)) for e in j.eqns)

    def count(j):
        n = 0
        for e in j.eqns:
            if e.primitive.name == "cond" and any(uses(b.jaxpr) for b in e.params["branches"]):
                n += 1
            n += sum(count(s) for s in _subjaxprs(e))
        return n

    return count(jaxpr)


def _subjaxprs(eqn):
    for value in eqn.params.values():
        for v in value if isinstance(value, (tuple, list)) else (value,):
            if isinstance(v, jax.extend.core.ClosedJaxpr):
                yield v.jaxpr
            elif isinstance(v, jax.extend.core.Jaxpr):
                yield v


def test_the_evaluation_is_one_compiled_call_that_replans_in_a_branch(runner, pair):
    evaluation, rollouts = pair
    assert isinstance(evaluation.compiled, jax.stages.Compiled) and evaluation.compile_seconds > 0
    assert rollouts.run_seconds > 0 and rollouts.compile_seconds == evaluation.compile_seconds
    assert rollouts.tcp_path.shape == (2, SHORT_STEPS, 3) and rollouts.actions.shape == (2, SHORT_STEPS, 4)
    assert rollouts.events.shape == (2, MAX_EVENTS) and rollouts.frames is None
    # the policy (its convolutions) sits in a lax.cond branch, not in a select run every step
    assert _cond_branches_with(evaluation.jaxpr.jaxpr, "conv_general_dilated") >= 1
    with pytest.raises(ValueError, match=r"seeds must have shape \(2,\)"):
        evaluation(runner, [1, 2, 3])


def test_vmapped_seeds_equal_the_same_episodes_run_one_after_the_other(short_env, runner, pair):
    """'scan' runs seed 3's episode, then resets for seed 11's, in one scan of 2 x T steps: each
    must equal its vmapped twin, so an episode depends on its seed alone."""
    _, rollouts = pair
    in_turn = compile_evaluation(short_env, runner, 2, over_seeds="scan")(runner, [3, 11], sampler_rng_seed=5)
    for i in range(2):
        for name in ("success", "failed", "stage", "events", "event_count", "steps"):
            np.testing.assert_array_equal(in_turn.__dict__[name][i], rollouts.__dict__[name][i], err_msg=name)
        # float32 rounding differs between batch sizes; the physics carries it on (<< 1 mm)
        np.testing.assert_allclose(in_turn.tcp_path[i], rollouts.tcp_path[i], atol=1e-3)
        np.testing.assert_allclose(in_turn.actions[i], rollouts.actions[i], atol=1e-3)
    # different seeds give different episodes (keyboard pose, sampler noise), actions stay in range
    assert not np.allclose(rollouts.actions[0], rollouts.actions[1])
    assert np.all(rollouts.actions >= LOW - 1e-4) and np.all(rollouts.actions <= HIGH + 1e-4)
    # episodes start at the home pose and move; a random policy cannot finish in 8 steps
    np.testing.assert_allclose(rollouts.tcp_path[:, 0], np.broadcast_to(short_env.home_tcp, (2, 3)), atol=1e-3)
    assert np.all(np.linalg.norm(rollouts.tcp_path[:, -1] - short_env.home_tcp, axis=-1) > 1e-3)
    assert not rollouts.success.any() and rollouts.failed.all() and np.all(rollouts.steps == SHORT_STEPS)


def test_a_physics_blow_up_fails_its_own_episode_with_its_reason_and_no_other(short_env, runner, pair):
    """BLOWN_SEED's scene explodes at reset: its episode must end at its first step as 'unstable
    physics', while seed 3, vmapped beside it, runs exactly as it does beside a healthy seed 11
    (the ``pair`` fixture, the same compiled call)."""
    evaluation, healthy = pair
    rollouts = evaluation(runner, [3, BLOWN_SEED], sampler_rng_seed=5)
    results = summary(rollouts, short_env, task="keyboard", variant="tfdp", sampler="ddpm")
    assert results["episodes"][1]["failure"] == {"reason": "unstable physics", "stage": 0}
    assert results["episodes"][1]["steps"] == 1 and results["failures"]["unstable physics"] == 1
    assert int(rollouts.metrics["physics_nan"][0]) == 0 and np.all(np.isfinite(rollouts.tcp_path))
    for name in ("success", "failed", "stage", "events", "event_count", "steps"):
        np.testing.assert_array_equal(rollouts.__dict__[name][0], healthy.__dict__[name][0], err_msg=name)
    np.testing.assert_allclose(rollouts.tcp_path[0], healthy.tcp_path[0], atol=1e-5)
    np.testing.assert_allclose(rollouts.actions[0], healthy.actions[0], atol=1e-5)


@struct.dataclass
class ExpertState:
    actions: jax.Array
    step: jax.Array



@struct.dataclass
class ExpertRunner:
    """The scripted expert behind the runner's interface, with the same chunked re-planning:
    every ``n`` steps it reads the next n actions off its episode's plan."""

    plan: expert_lib.Plan
    n: int = struct.field(pytree_node=False, default=4)

    def init(self, camera, max_trace_len):
        return ExpertState(actions=jnp.zeros((self.n, 4), jnp.float32), step=jnp.zeros((), jnp.int32))

    def step(self, state, obs, rng):
        slot = state.step % self.n
        chunk = lambda: jax.vmap(lambda k: expert_lib.action(self.plan, state.step + k))(jnp.arange(self.n))
        actions = jax.lax.cond(slot == 0, chunk, lambda: state.actions)
        return actions[slot], state.replace(actions=actions, step=state.step + 1)


def test_the_scripted_expert_succeeds_through_the_rollout_loop():
    env = make_env("keyboard", image_size=16)
    seeds = jnp.array([0], jnp.int32)  # one seed: a vmapped batch of 2 runs ~100x slower on CPU
    reset_keys = jax.random.split(jax.random.PRNGKey(77), 1)  # a scene of no seed's own
    plans = jax.jit(jax.vmap(lambda k: env.expert_plan(env.reset(k), jax.random.fold_in(k, 1))))(reset_keys)
    expert = ExpertRunner(plans)
    evaluation = compile_evaluation(env, expert, 1, runner_axes=0)
    rollouts = evaluation(expert, seeds, reset_keys=reset_keys)
    results = summary(rollouts, env, task="keyboard", variant="expert", sampler="none")
    for episode in results["episodes"]:
        assert episode["success"], episode
        assert episode["events"] == ["space", "delete", "space"] and episode["stage"] == 3
        assert episode["failure"] is None and episode["steps"] < env.max_steps
    # the expert's actions are the plan's poses at t + 1 until the episode ends
    for i in range(len(seeds)):
        t = np.arange(int(rollouts.steps[i]))
        plan_i = jax.tree.map(lambda x: x[i], plans)
        expected = np.stack([np.asarray(expert_lib.pose_at(plan_i, float(k + 1))) for k in t])
        np.testing.assert_allclose(rollouts.actions[i, t], expected, atol=1e-5)
    # frozen once done: the TCP path holds still after the last step
    end = int(rollouts.steps[0])
    assert end < env.max_steps - 10
    np.testing.assert_array_equal(rollouts.tcp_path[0, end:], np.broadcast_to(
        rollouts.tcp_path[0, end], rollouts.tcp_path[0, end:].shape))


def _hand_made_rollouts(frames=None, camera=None) -> Rollouts:
    events = np.full((3, MAX_EVENTS), -1, np.int32)
    events[0, :3] = [0, 1, 0]  # space, delete, space: success
    events[1, :2] = [0, 4]  # space, decoy_e: wrong press at stage 1
    events[2, :1] = [0]  # space, then ran out of time at stage 1
    path = np.zeros((3, 5, 3), np.float32) + np.array([0.5, 0.0, 0.2], np.float32)
    path[:, :, 1] += np.linspace(-0.1, 0.1, 5, dtype=np.float32)
    zeros = np.zeros(3, np.int32)
    return Rollouts(
        seeds=np.array([4, 5, 6]), success=np.array([True, False, False]),
        failed=np.array([False, True, True]), stage=np.array([3, 1, 1]), events=events,
        event_count=np.array([3, 2, 1]), steps=np.array([4, 3, 5]), tcp_path=path,
        actions=np.zeros((3, 5, 4), np.float32),
        metrics=dict(action_nan=zeros, action_clipped=zeros, physics_nan=zeros),
        camera=camera, frames=frames, compile_seconds=1.0, run_seconds=2.0)


def test_summary_names_events_and_classifies_failures(short_env):
    results = summary(_hand_made_rollouts(), short_env, task="keyboard", variant="tfdp", sampler="ddim",
                      sampler_steps=10)
    assert results["success"] == [True, False, False] and results["success_rate"] == pytest.approx(1 / 3)
    assert results["seeds"] == [4, 5, 6] and results["stage"] == [3, 1, 1]
    # where it was measured: the tests run on JAX's CPU backend
    assert results["device"].startswith(f"cpu x{len(jax.local_devices())} (")
    assert f"{os.cpu_count()} host cores" in results["device"] and jax.__version__ in results["device"]
    assert [e["events"] for e in results["episodes"]] == [["space", "delete", "space"],
                                                          ["space", "decoy_e"], ["space"]]
    assert [e["failure"] for e in results["episodes"]] == [
        None, {"reason": "wrong event", "stage": 1, "event": "decoy_e"},
        {"reason": "time limit", "stage": 1}]
    assert results["failures"] == {"wrong event": 1, "time limit": 1}
    assert failure_of(False, 0, [], 2) == {"reason": "unstable physics", "stage": 0}
    assert "1/3 successes" in summary_line(results) and json.loads(json.dumps(results)) == results


def test_video_frames_paint_the_projected_tcp_path(tmp_path):
    size = 24
    camera = Camera.look_at(jnp.array([0.5, 0.0, 1.0]), jnp.array([0.5, 0.0, 0.0]),
                            jnp.array([1.0, 0.0, 0.0]), 60.0, size, size)
    batched = jax.tree.map(lambda x: jnp.stack([x] * 3), camera)
    frames = np.full((5, size, size, 3), 90, np.uint8)
    rollouts = _hand_made_rollouts(frames=frames, camera=batched)
    panels = trace_view_frames(rollouts, SMOKE.rendering)
    assert panels.shape == (4, size, 3 * size, 3)  # seed 4's episode ended after 4 steps
    K, T_cw = np.asarray(camera.K, np.float64), np.asarray(camera.T_cw, np.float64)
    overlay, trace, focused = np.split(panels[-1].astype(int), 3, axis=1)
    for p in rollouts.tcp_path[0, :4]:
        x_cam = T_cw[:3, :3] @ p + T_cw[:3, 3]
        u, v = np.round((K @ (x_cam / x_cam[2]))[:2]).astype(int)
        assert trace[v, u].max() > 0  # painted where the path projects
        np.testing.assert_array_equal(overlay[v, u], trace[v, u])  # and drawn over the global view
        assert focused[v, u].max() > 45  # the field lights the path: >= half the image there
    assert trace[0].max() == 0 and np.all(overlay[0] == 90)  # far from the path: untouched
    assert focused[0].max() < 10  # and dark in the trace-focused view
    import imageio.v2 as imageio
    import imageio.v3 as iio

    write_video(rollouts, str(tmp_path / "rollout.gif"), SMOKE.rendering, min_height=48)
    assert len(imageio.mimread(str(tmp_path / "rollout.gif"))) == 4
    assert iio.immeta(str(tmp_path / "rollout.gif"))["duration"] == 100  # ms: 10 frames/s
    path = plot_trajectories(rollouts, str(tmp_path / "paths.png"))
    assert (tmp_path / "paths.png").stat().st_size > 1000 and path.endswith("paths.png")


def test_seed_parsing_and_sampler_override(runner):
    assert parse_seeds("0-3") == [0, 1, 2, 3] and parse_seeds("1,5,7") == [1, 5, 7]
    assert parse_seeds("0-2,9") == [0, 1, 2, 9]
    for bad in ("a-b", "5-2", "1,1"):
        with pytest.raises(ValueError, match="seed"):
            parse_seeds(bad)
    ddim = with_sampler(runner.policy, "ddim", 5)
    assert (ddim.config.sampler, ddim.config.num_inference_steps) == ("ddim", 5)
    assert ddim.sampler.num_inference_steps == 5 and ddim.config.variant == runner.policy.config.variant
    with pytest.raises(ValueError, match="flow"):
        with_sampler(runner.policy, "flow", None)


def test_each_evaluation_setting_gets_its_own_default_folder():
    from experiments.evaluate import default_out_dir

    assert default_out_dir("run", "ddim") == os.path.join("run", "eval_ddim")
    assert default_out_dir("run", "ddpm", 100, 8, 270, 1, "data/demos", 3) == os.path.join(
        "run", "eval_ddpm_100_act8_max270_dist1_demos_seed3")
    settings = [{"steps": 5}, {"n_action_steps": 2}, {"max_steps": 90}, {"disturbance": 2},
                {"demos": "data/demos"}, {"sampler_rng_seed": 1}]
    assert len({default_out_dir("run", "ddim", **setting) for setting in [{}, *settings]}) == 7


def test_the_action_steps_override_keeps_the_network_and_rejects_a_longer_horizon(runner):
    config = runner.policy.config
    executed = config.prediction_horizon - config.obs_steps + 1  # the most one chunk holds
    longest = with_action_steps(runner.policy, executed)
    assert longest.config.n_action_steps == executed
    # the network's own sample holds them all, and the first of them is what 1 executed action is
    size = config.crop_size[0]
    obs = {s: np.full((config.obs_steps, size, size, 3), 90, np.uint8) for s in config.streams}
    obs["ee_pos"] = np.tile(np.float32([0.4, 0.0, 0.3]), (config.obs_steps, 1))
    rng = jax.random.PRNGKey(2)
    actions = jax.jit(longest.predict_action)(runner.params, obs, rng)
    first = jax.jit(with_action_steps(runner.policy, 1).predict_action)(runner.params, obs, rng)
    assert actions.shape == (executed, 4) and np.isfinite(actions).all()
    np.testing.assert_allclose(first, actions[:1], rtol=1e-6)
    assert with_action_steps(runner.policy, None) is runner.policy
    # dp_histact's 8 observations and 4 actions predict 12 steps; executing 1 keeps the 12
    histact = runner.policy.replace(config=dataclasses.replace(PAPER, variant="dp_histact"))
    assert histact.config.prediction_horizon == 12
    assert with_action_steps(histact, 1).config.prediction_horizon == 12
    for bad in (0, executed + 1):
        with pytest.raises(ValueError, match=f"1-{executed} .*predicts {config.prediction_horizon}"):
            with_action_steps(runner.policy, bad)


def test_the_cli_evaluates_a_checkpoint_and_writes_consistent_results(tmp_path, runner, capsys):
    from experiments.evaluate import main
    from tfdp_jax.training import (TrainConfig, checkpoint_manager, create_train_state, save_state,
                                   write_run_files)

    run = str(tmp_path / "run")
    config = TrainConfig(batch_size=2, num_steps=1)
    write_run_files(run, runner.policy, config)
    save_state(checkpoint_manager(run, config), create_train_state(runner.policy, config))
    out = tmp_path / "eval"
    # one seed, SHORT_STEPS steps: test_pipeline's evaluation, one compiled program for both
    assert main(["--checkpoint", run, "--eval-seeds", "3-3", "--max-steps", str(SHORT_STEPS),
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].startswith("compile ") and " s, run " in printed[0]
    assert printed[1].startswith("keyboard tfdp ddpm(20 steps): 0/1 successes")
    results = json.loads((out / "results.json").read_text())
    assert results["seeds"] == [3] and results["variant"] == "tfdp" and results["sampler"] == "ddpm"
    assert results["success"] == [False] and results["success_rate"] == 0.0
    assert [e["seed"] for e in results["episodes"]] == [3] and results["checkpoint_step"] == 0
    assert all(e["failure"]["reason"] == "time limit" for e in results["episodes"])
    assert (out / "trajectories.png").exists()


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory, runner):
    """A run folder holding the smoke runner's initial parameters as its step-0 checkpoint."""
    from tfdp_jax.training import (TrainConfig, checkpoint_manager, create_train_state, save_state,
                                   write_run_files)

    run = str(tmp_path_factory.mktemp("run"))
    config = TrainConfig(batch_size=2, num_steps=1)
    write_run_files(run, runner.policy, config)
    save_state(checkpoint_manager(run, config), create_train_state(runner.policy, config))
    return run


@pytest.fixture
def precomputed(pair, monkeypatch):
    """The CLI's evaluation answered by the ``pair`` fixture's rollouts of seeds 3 and 11 (the
    rollout itself is tested above; this leaves what the CLI does with its results)."""
    import tfdp_jax.eval

    _, rollouts = pair
    monkeypatch.setattr(tfdp_jax.eval, "compile_evaluation",
                        lambda env, runner, num_seeds, **options: lambda *args: rollouts)
    return ["--eval-seeds", "3,11", "--max-steps", str(SHORT_STEPS)]


def test_without_matplotlib_the_results_are_written_and_one_line_names_the_extra(run_folder, precomputed, pair,
                                                                                 tmp_path, monkeypatch, capsys):
    from experiments.evaluate import main

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ModuleNotFoundError
    out = tmp_path / "eval"
    assert main(["--checkpoint", run_folder, *precomputed, "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["seeds"] == [3, 11] and results["success"] == [False, False]
    assert results["files"] == {"results": str(out / "results.json"), "paths": str(out / "paths.npz")}
    _, rollouts = pair
    paths = np.load(out / "paths.npz")
    np.testing.assert_array_equal(paths["tcp_path"], np.asarray(rollouts.tcp_path))
    np.testing.assert_array_equal(paths["steps"], np.asarray(rollouts.steps))
    assert not (out / "trajectories.png").exists()
    skipped = [line for line in capsys.readouterr().err.splitlines() if "skipped" in line]
    assert skipped == ["skipped the trajectories (matplotlib is missing: pip install -e '.[viz]')"]


def test_a_full_disk_at_the_results_still_reports_the_numbers(run_folder, precomputed, tmp_path,
                                                              monkeypatch, capsys):
    import experiments.evaluate

    def disk_full(path, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(experiments.evaluate, "write_json", disk_full)
    out = tmp_path / "eval"
    assert experiments.evaluate.main(["--checkpoint", run_folder, *precomputed, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"could not write {out / 'results.json'} (No space left on device)" in err
    assert "the results were: keyboard tfdp ddpm(20 steps): 0/2 successes" in err


@struct.dataclass
class CountingState:
    t: jax.Array
    done: jax.Array = False
    success: jax.Array = False
    failed: jax.Array = False
    stage: jax.Array = 0
    events: jax.Array = 0
    event_count: jax.Array = 0
    metrics: jax.Array = 0


class CountingEnv:
    """Just enough of the Env interface for make_rollout: a counter of 7 steps, no physics."""

    max_steps = 7

    def reset(self, key):
        return CountingState(t=jnp.zeros((), jnp.int32))

    def camera(self, state, name):
        return jnp.zeros(())

    def observe(self, state):
        return {"ee_pos": jnp.zeros(3), "global": jnp.zeros((2, 2, 3), jnp.uint8)}

    def step(self, state, action):
        return state.replace(t=state.t + 1)


@struct.dataclass
class ZeroRunner:
    def init(self, camera, max_trace_len):
        return jnp.zeros(())

    def step(self, state, obs, rng):
        return jnp.zeros(4), state


@pytest.mark.parametrize("over_seeds", ["vmap", "scan"])
def test_progress_reports_add_up_to_every_episode_step(over_seeds):
    reports = []
    evaluation = compile_evaluation(CountingEnv(), ZeroRunner(), 3, over_seeds=over_seeds,
                                    on_steps=lambda n: reports.append(int(n)), report_every=3)
    rollouts = evaluation(ZeroRunner(), [0, 1, 2])
    jax.effects_barrier()
    assert np.all(np.asarray(rollouts.steps) == 7)
    assert sum(reports) == 3 * 7
    # every 3 control steps and at the end (7 = 3 + 3 + 1): per call all 3 seeds under vmap, one under scan
    expected = [9, 9, 3] if over_seeds == "vmap" else [3, 3, 1] * 3
    assert sorted(reports) == sorted(expected)


@struct.dataclass
class ConstantRunner:
    """Acts ``action`` (float32[4], a pytree leaf like a policy's parameters) at every step."""

    action: jax.Array

    def init(self, camera, max_trace_len):
        return jnp.zeros(())

    def step(self, state, obs, rng):
        return self.action, state


DEBUG_TABLES = ("FileNames", "FunctionNames", "FileLocations", "StackFrames")


def program_text(compiled) -> str:
    """A compiled program's HLO without its source locations (the debug tables and each
    instruction's metadata), which differ between a fresh compile and one the persistent
    cache returns (the same program, its tables in another order)."""
    blocks = [b for b in compiled.as_text().split("\n\n") if b.split("\n", 1)[0] not in DEBUG_TABLES]
    return re.sub(r", metadata=\{[^}]*\}", "", "\n\n".join(blocks))


def test_trained_and_restored_parameters_share_one_compiled_evaluation():
    """Parameters as training leaves them (indexed out of a pmap: a one-device mesh) and as a
    checkpoint restores them (one device) compile to one program, which runs with either."""
    action = np.array([0.1, 0.2, 0.3, 1.0], np.float32)
    pmapped = jax.pmap(lambda a: a)(action[None])[0]
    restored = jax.device_put(action, jax.local_devices()[0])
    assert pmapped.sharding != restored.sharding
    evaluations = [compile_evaluation(CountingEnv(), ConstantRunner(a), 2) for a in (pmapped, restored)]
    assert program_text(evaluations[0].compiled) == program_text(evaluations[1].compiled)
    for evaluation in evaluations:
        for a in (pmapped, restored):
            rollouts = evaluation(ConstantRunner(a), [0, 1])
            np.testing.assert_array_equal(rollouts.actions, np.broadcast_to(action, (2, 7, 4)))
