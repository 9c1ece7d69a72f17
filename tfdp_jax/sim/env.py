"""The batched environment API (MuJoCo Playground style): ``reset(rng) -> State``, ``step(State, a)``.

A control step (``control_dt`` = 0.1 s) takes an action ``a = (x, y, z, grip)``: an absolute TCP
target in the base frame and a gripper command in [0, 1] (0 open, 1 closed). It

1. sanitises the action: a non-finite action holds the previous target, and the target is clipped
   to the workspace box ``[action_low, action_high]`` (both counted in ``metrics``);
2. turns it into joint commands by differential IK (``controller.ik_command``);
3. runs ``substeps`` physics steps (``mjx.step``), the servo targets ramping linearly from the previous command to
   the new one, and lets the task watch every substep (``_after_substep``: key presses, grasps);
   the substeps are unrolled, or looped in programs compiled by ``tfdp_jax.sim.compiling.jit``;
4. marks the episode failed and keeps the previous physics state if the new one is not finite;
5. lets the task update ``success``, ``failed`` and ``stage`` (``_evaluate``).

Everything is pure and shape-static, so ``reset`` and ``step`` run under ``jit``, ``vmap`` and
``lax.scan``. A task subclass provides the MJCF of its objects, a randomised reset, the rules
(``_evaluate``, the names of its event codes) and the scripted expert (``expert_plan``);
per-episode randomisation of fixed bodies lives in ``state.info`` and reaches the physics through
``model_of(state)`` (a copy of the MJX model with those bodies moved). Its options are a frozen
dataclass derived from ``EnvConfig``.

``EnvConfig.disturbance`` > 0 adds the paper's visual disturbances for evaluation
(``tfdp_jax.sim.disturbance``): distractors and clutter drawn per reset from a key of their own,
clear of the robot's base and of the task's ``keep_out`` regions, placed and coloured through the
episode's model (``episode_model``: the task's ``model_of`` plus the disturbance). They collide
with nothing, so an episode's task scene and physics are those of the clean episode of the same
key (up to float32 rounding: XLA compiles the kinematics of the larger model apart).
"""

import abc
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from tfdp_jax.sim import compiling
from tfdp_jax.sim import disturbance as disturbance_lib
from tfdp_jax.sim import expert
from tfdp_jax.sim.robot import controller as control
from tfdp_jax.sim.robot import fr3, scene

MAX_EVENTS = 16


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The options every task has; a task's config subclasses it with its own defaults.

    Attributes:
      max_steps: the time limit in control steps.
      image_size: side of the square camera images (pixels).
      control_dt: seconds per control step, a whole multiple of ``timestep``.
      timestep: the physics step (s).
      workspace_low / workspace_high: the box (m, base frame) that TCP targets are clipped to.
      controller: the differential-IK gains.
      home_tolerance: how near home (m) the TCP must end (``Env.sequence_then_home``).
      disturbance: the visual disturbance level, for evaluation (0: none;
        ``tfdp_jax.sim.disturbance.LEVELS``).
      global_camera_tilt_deg: the global camera's tilt from straight down, towards the side of
        the table away from the robot (``scene.global_camera``; 0: straight down). A scene
        option (``SCENE_OPTIONS``): a policy is evaluated with its demonstrations' value.
    """

    max_steps: int = 180
    image_size: int = 128
    control_dt: float = 0.1
    timestep: float = 0.02
    workspace_low: tuple[float, float, float] = (0.25, -0.30, 0.005)
    workspace_high: tuple[float, float, float] = (0.75, 0.30, 0.55)
    controller: control.ControllerConfig = control.ControllerConfig()
    home_tolerance: float = 0.03
    disturbance: int = 0
    global_camera_tilt_deg: float = 0.0


SCENE_OPTIONS = ("global_camera_tilt_deg",)
"""The ``EnvConfig`` fields that change what the cameras see of the same scene: the trained
policy's evaluation must use its demonstrations' values (``scene_options``)."""


def scene_options(task_config: dict) -> dict:
    """The ``SCENE_OPTIONS`` a dataset's ``meta.json`` ``task_config`` record holds (a record
    written before an option existed lacks it: the default applies)."""
    return {name: task_config[name] for name in SCENE_OPTIONS if name in task_config}


@struct.dataclass
class State:
    """One environment's state (batch it with ``vmap``).

    Attributes:
      data: the MJX physics data.
      success: bool[], the task is done successfully (latched).
      failed: bool[], a wrong event, unstable physics or the time limit ended the episode (latched).
      stage: int32[], the task's progress counter (e.g. correct key presses so far).
      events: int32[MAX_EVENTS], task event codes in order (e.g. ids of the keys pressed); -1 unused.
      event_count: int32[], number of events registered (may exceed MAX_EVENTS; extra ones dropped).
      t: int32[], control steps taken.
      metrics: dict of scalar counters (action_nan, action_clipped, physics_nan).
      info: dict of task arrays (joint command, last target, randomised poses, detector state).
    """

    data: mjx.Data
    success: jax.Array
    failed: jax.Array
    stage: jax.Array
    events: jax.Array
    event_count: jax.Array
    t: jax.Array
    metrics: dict
    info: dict

    @property
    def done(self) -> jax.Array:
        return self.success | self.failed

    def add_event(self, code: jax.Array, when: jax.Array) -> "State":
        """Appends ``code`` to the event buffer where ``when`` is true (a no-op otherwise)."""
        slot = jnp.where(when, self.event_count, MAX_EVENTS)  # out of range -> dropped
        events = self.events.at[slot].set(code, mode="drop")
        return self.replace(events=events, event_count=self.event_count + when.astype(jnp.int32))


def sequence_progress(state: State, sequence: tuple[int, ...]) -> tuple[jax.Array, jax.Array]:
    """``(stage, wrong)`` of the registered events against the expected ``sequence`` of codes.

    ``stage`` = the length of the longest prefix of ``state.events`` equal to ``sequence``;
    ``wrong`` = some registered event differs from ``sequence`` at its position, or there are more
    events than ``sequence`` has.
    """
    expected = jnp.full((MAX_EVENTS,), -1, jnp.int32).at[: len(sequence)].set(jnp.asarray(sequence))
    registered = jnp.arange(MAX_EVENTS) < state.event_count
    wrong = jnp.any(registered & (state.events != expected)) | (state.event_count > len(sequence))
    stage = jnp.sum(jnp.cumprod(registered & (state.events == expected))).astype(jnp.int32)
    return stage, wrong


def _descends_from(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
    """``body`` is ``ancestor`` or lies below it in the kinematic tree."""
    while body != ancestor and body != 0:
        body = model.body_parentid[body]
    return body == ancestor


class Env(abc.ABC):
    """Base class: the FR3 on the table, the controller, the cameras and the step loop.

    Attributes:
      config: the task's ``EnvConfig`` (subclass).
      mj_model / mjx_model: the compiled MuJoCo model and its MJX copy.
      control_dt: seconds per control step; ``substeps`` physics steps of ``mj_model.opt.timestep``.
      max_steps: the time limit in control steps.
      image_size: side of the square camera images (pixels).
      camera_names: ('global', 'side', 'wrist').
      event_names: the names of the task's event codes (code ``i`` is ``event_names[i]``).
      home_tcp: float32[3], TCP position at the ready pose (episodes start and end there).
      action_low / action_high: float32[4], the workspace box of (x, y, z) and grip in [0, 1].
      hand_reach: how far (m, in the table plane) the hand and fingers reach from the TCP.
      distractors: the disturbance's slots in the model (``disturbance.Distractors``), or None.
    """

    camera_names = scene.CAMERA_NAMES
    action_layout = ("x", "y", "z", "grip")

    def __init__(self, config: EnvConfig, objects_xml: str):
        control_dt, timestep = config.control_dt, config.timestep
        substeps = round(control_dt / timestep)
        if substeps < 1 or abs(substeps * timestep - control_dt) > 1e-9:
            raise ValueError(f"control_dt ({control_dt}) must be a whole multiple of timestep ({timestep})")
        if int(config.image_size) < 1:
            raise ValueError(f"image_size must be a positive int, got {config.image_size}")
        levels = (0, *disturbance_lib.LEVELS)
        if config.disturbance not in levels:
            raise ValueError(f"disturbance must be one of {levels}, got {config.disturbance!r}")
        self.config = config
        global_camera = scene.global_camera(config.global_camera_tilt_deg)
        self.mj_model = scene.build_model(objects_xml + disturbance_lib.scene_xml(config.disturbance),
                                          timestep=timestep, global_camera_spec=global_camera)
        self.distractors = (disturbance_lib.Distractors.from_model(self.mj_model, config.disturbance)
                            if config.disturbance else None)
        self.mjx_model = mjx.put_model(self.mj_model)
        self.arm = control.ArmIndex.from_model(self.mj_model)
        self.controller_config = config.controller
        self.control_dt = float(control_dt)
        self.substeps = int(substeps)
        self.max_steps = int(config.max_steps)
        self.image_size = int(config.image_size)
        self.action_low = np.array([*config.workspace_low, 0.0], np.float32)
        self.action_high = np.array([*config.workspace_high, 1.0], np.float32)

        home = mujoco.MjData(self.mj_model)
        home.qpos[:] = scene.home_qpos(self.mj_model)
        home.ctrl[self.arm.arm_actuators] = fr3.READY_POSE
        mujoco.mj_forward(self.mj_model, home)
        self._home_data = home
        self.q_home = np.asarray(fr3.READY_POSE, np.float32)
        self.home_tcp = home.site_xpos[self.arm.tcp_site].astype(np.float32)
        self.tool_rotation = home.site_xmat[self.arm.tcp_site].reshape(3, 3).astype(np.float32)
        self._camera_ids = {n: self.mj_model.camera(n).id for n in self.camera_names}
        hand = self.mj_model.site_bodyid[self.arm.tcp_site]
        in_hand = [g for g in range(self.mj_model.ngeom)
                   if _descends_from(self.mj_model, self.mj_model.geom_bodyid[g], hand)]
        self.hand_reach = float(max(np.linalg.norm(home.geom_xpos[g, :2] - self.home_tcp[:2])
                                    + self.mj_model.geom_rbound[g] for g in in_hand))

    # ----------------------------------------------------------------------- task hooks
    def _reset_task(self, rng: jax.Array, data: mjx.Data) -> tuple[mjx.Data, dict]:
        """Randomises the task objects; returns the data and the task's ``info`` entries."""
        return data, {}

    def model_of(self, state_info: dict) -> mjx.Model:
        """The MJX model of one episode (fixed bodies moved by its randomisation)."""
        return self.mjx_model

    def keep_out(self, state_info: dict) -> disturbance_lib.KeepOut:
        """Where distractors must not stand in this episode: the task's objects and where the
        hand reaches low. Default: the whole workspace box (``config.workspace_low/high``)."""
        low, high = np.asarray(self.config.workspace_low[:2]), np.asarray(self.config.workspace_high[:2])
        return disturbance_lib.KeepOut.box((low + high) / 2, (high - low) / 2)

    def episode_model(self, state_info: dict) -> mjx.Model:
        """The task's ``model_of`` with the episode's visual disturbance (if any) applied."""
        model = self.model_of(state_info)
        if self.distractors is None:
            return model
        return self.distractors.apply(model, state_info["disturbance"])

    def _after_substep(self, state: State) -> State:
        """Watches one physics substep (register events); default: nothing."""
        return state

    @property
    @abc.abstractmethod
    def event_names(self) -> tuple[str, ...]:
        """The names of the task's event codes (a class attribute in each task)."""

    @abc.abstractmethod
    def _evaluate(self, state: State) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(success, failed, stage)`` of the task after a control step (before latching)."""

    @abc.abstractmethod
    def expert_plan(self, state: State, rng: jax.Array) -> expert.Plan:
        """The scripted demonstration of the episode that starts at ``state`` (jittered by ``rng``)."""

    # ----------------------------------------------------------------------------- the API
    def reset(self, rng: jax.Array) -> State:
        """A fresh episode: the arm at the ready pose, fingers closed, the task randomised."""
        data = mjx.put_data(self.mj_model, self._home_data)
        data, task_info = self._reset_task(rng, data)
        info = dict(
            q_command=jnp.asarray(self.q_home),
            target=jnp.asarray(np.append(self.home_tcp, 1.0), jnp.float32),
            **task_info,
        )
        if self.distractors is not None:
            keep_out = disturbance_lib.robot_keep_out(self.home_tcp) + self.keep_out(info)
            info["disturbance"] = self.distractors.draw(
                jax.random.fold_in(rng, disturbance_lib.STREAM), keep_out)
        model = self.episode_model(info)
        data = mjx.camlight(model, mjx.kinematics(model, data))
        zero = jnp.zeros((), jnp.int32)
        return State(
            data=data,
            success=jnp.zeros((), bool),
            failed=jnp.zeros((), bool),
            stage=zero,
            events=jnp.full((MAX_EVENTS,), -1, jnp.int32),
            event_count=zero,
            t=zero,
            metrics=dict(action_nan=zero, action_clipped=zero, physics_nan=zero),
            info=info,
        )

    def sanitize_action(self, action: jax.Array, previous: jax.Array):
        """``(target (4,), was_nan, was_clipped)``: hold ``previous`` if not finite, clip to the box."""
        action = jnp.asarray(action, jnp.float32)
        is_nan = ~jnp.all(jnp.isfinite(action))
        action = jnp.where(is_nan, previous, action)
        clipped = jnp.clip(action, self.action_low, self.action_high)
        return clipped, is_nan, jnp.any(clipped != action)

    def step(self, state: State, action: jax.Array) -> State:
        """One control step (see the module docstring). ``action``: float32[4] = (x, y, z, grip)."""
        if jnp.shape(action) != (4,):
            raise ValueError(f"action must have shape (4,) = (x, y, z, grip), got {jnp.shape(action)}")
        target, is_nan, clipped = self.sanitize_action(action, state.info["target"])
        q_prev = state.info["q_command"]
        q_next = control.ik_command(
            q_prev, target[:3], jnp.asarray(self.tool_rotation), jnp.asarray(self.q_home),
            self.control_dt, self.controller_config)
        fingers = control.finger_command(target[3])

        def substep(s: State, k):
            alpha = (k + 1.0) / self.substeps
            ctrl = s.data.ctrl.at[self.arm.arm_actuators].set(q_prev + alpha * (q_next - q_prev))
            ctrl = ctrl.at[self.arm.finger_actuators].set(fingers)
            s = s.replace(data=mjx.step(self.episode_model(s.info), s.data.replace(ctrl=ctrl)))
            return self._after_substep(s), None

        # Looped only in programs compiled for it (``tfdp_jax.sim.compiling``): elsewhere XLA:CPU
        # runs a loop of physics steps nested in the caller's loop ~90x slower than unrolled.
        stepped, _ = jax.lax.scan(substep, state, jnp.arange(self.substeps, dtype=jnp.float32),
                                  unroll=not compiling.substeps_looped())
        finite = jnp.all(jnp.isfinite(stepped.data.qpos)) & jnp.all(jnp.isfinite(stepped.data.qvel))
        stepped = jax.tree.map(lambda new, old: jnp.where(finite, new, old), stepped, state)

        metrics = dict(state.metrics)
        metrics["action_nan"] += is_nan.astype(jnp.int32)
        metrics["action_clipped"] += clipped.astype(jnp.int32)
        metrics["physics_nan"] += (~finite).astype(jnp.int32)
        info = dict(stepped.info, q_command=q_next, target=target)
        stepped = stepped.replace(t=state.t + 1, metrics=metrics, info=info)

        success, failed, stage = self._evaluate(stepped)
        failed = failed | ~finite | ((stepped.t >= self.max_steps) & ~success)
        open_ = ~state.done
        return stepped.replace(
            success=state.success | (open_ & success),
            failed=state.failed | (open_ & failed & ~success),
            stage=jnp.where(open_, stage, state.stage),
        )

    def sequence_then_home(self, state: State, sequence: tuple[int, ...]):
        """``(success, wrong, stage)`` of a task whose goal is ``sequence`` of events, then the TCP
        within ``config.home_tolerance`` of home (``sequence_progress`` gives stage and wrong)."""
        stage, wrong = sequence_progress(state, sequence)
        near_home = jnp.linalg.norm(self.tcp_pos(state) - jnp.asarray(self.home_tcp)) < self.config.home_tolerance
        return (stage == len(sequence)) & ~wrong & near_home, wrong, stage

    def tcp_pos(self, state: State) -> jax.Array:
        """float32[3], the TCP site position (base frame)."""
        return state.data.site_xpos[self.arm.tcp_site].astype(jnp.float32)

    def camera(self, state: State, name: str):
        """The ``tfdp_jax.trace.Camera`` of camera ``name`` at the current state (OpenCV axes)."""
        from tfdp_jax.trace import Camera

        if name not in self._camera_ids:
            raise ValueError(f"camera name must be one of {self.camera_names}, got {name!r}")
        cam = self._camera_ids[name]
        return Camera.from_mujoco(state.data.cam_xpos[cam], state.data.cam_xmat[cam],
                                  float(self.mj_model.cam_fovy[cam]), self.image_size, self.image_size)

    def render(self, state: State, camera) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(rgb uint8 (H, W, 3), depth float32 (H, W), geom_id int32 (H, W))`` seen by ``camera``."""
        from tfdp_jax.sim import render

        return render.render(self.episode_model(state.info), state.data, camera)

    def observe(self, state: State) -> dict:
        """dict(global, side, wrist: uint8 (H, W, 3); ee_pos: float32 (3,) = TCP position)."""
        obs = {name: self.render(state, self.camera(state, name))[0] for name in self.camera_names}
        obs["ee_pos"] = self.tcp_pos(state)
        return obs
