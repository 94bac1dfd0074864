"""Closed-loop rollouts: the planner drives the ego through logged scenes.

At every step of a scene the sample is rebuilt at the *simulated* ego pose from
the logged AV-grade agents of that frame (`samples.build_sample`), the policy
predicts T poses, and the ego jumps to the first one (as l5kit's closed loop
does). Agents replay their log (they do not react; the study's setting) or, with
`ClosedLoopParams.reactive`, keep their logged paths but brake by IDM for the
ego and the agent ahead (`reactive_agents`). The ego history the planner
sees is the path it drove (the simulated poses written over the log, as l5kit's
simulator does), so a raster with ego history never shows the expert's past; the
logged path is kept for the off-reference check and the expert future.

A rollout is a loop over time of a batch of scenes: the samples of all
scenes are built by `vmap`, the policy sees them as one batch, and the per-scene
bookkeeping is vmapped. `simulate` runs queues of scenes, refilling a stopped
scene's slot with the next one (`rollout_queue`; the same outcomes).

What a step checks (collision, off reference, end) and when a scene stops:
`advance`; the rates and the passive rear collisions: `closed_loop_metrics`.
"""

from __future__ import annotations

import enum
import functools
from typing import Callable, Iterable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import tqdm

from avplan_jax import geometry
from avplan_jax.data import samples as samples_lib
from avplan_jax.data import structs
from avplan_jax.evaluation import collision
from avplan_jax.evaluation import policies
from avplan_jax.evaluation import reactive_agents
from avplan_jax.evaluation import scene_batching

METRES_PER_1000_KM = 1e6
# Speeds come from 10 Hz positions, where perception jitter of a centimetre
# or so is ~0.1 m/s: a slower ego must be slower than the expert by more.
PASSIVE_SPEED_MARGIN_MPS = 0.1
# l5kit's closed-loop notebook simulates 5 s: log-replayed agents are
# trustworthy only for the first seconds, so the share of scenes still driving
# after this much simulated time is reported beside the whole-scene figure.
SHORT_HORIZON_S = 5.0
AGENT_MODES = ("log_replay", "reactive", "both")


class StopReason(enum.IntEnum):
  """Why a scene's rollout stopped."""

  RUNNING = 0  # only inside a rollout; never in a finished one
  END = 1  # reached the scene's last frame or the step budget
  COLLISION = 2
  OFF_REFERENCE = 3


class ClosedLoopParams(NamedTuple):
  """Static settings of a rollout (hashable: they select the compilation).

  Attributes:
    sample_shape: sizes of the samples the policy sees.
    start_frame: frame the ego starts from, at its logged pose.
    max_steps: scan length; scenes end earlier at their last frame.
    max_deviation_m: off-reference threshold [m].
    reference_window_frames: -1 = whole logged path, w >= 0 = frames within +-w
      of the current frame (see `advance`).
    reactive: None = agents replay their log; `ReactiveParams` = reactive
      agents (`reactive_agents`).
  """

  sample_shape: samples_lib.SampleShape
  start_frame: int
  max_steps: int
  max_deviation_m: float
  reference_window_frames: int = -1
  reactive: reactive_agents.ReactiveParams | None = None

  @classmethod
  def from_config(
      cls, config, num_frames: int, reactive: bool = False
  ) -> "ClosedLoopParams":
    """Params from `config.eval`/`config.data` for scenes padded to `num_frames`;
    `reactive` selects reactive agents with the `config.eval.reactive_*` IDM."""
    start = config.eval.closed_loop_start_frame
    if not 0 <= start < num_frames - 1:
      raise ValueError(
          f"config.eval.closed_loop_start_frame={start} leaves no step in scenes "
          f"of {num_frames} frames"
      )
    steps = num_frames - 1 - start
    if config.eval.closed_loop_max_steps > 0:
      steps = min(steps, config.eval.closed_loop_max_steps)
    return cls(
        sample_shape=samples_lib.SampleShape.from_config(config.data),
        start_frame=start,
        max_steps=steps,
        max_deviation_m=config.eval.max_deviation_m,
        reference_window_frames=config.eval.reference_window_frames,
        reactive=(
            reactive_agents.ReactiveParams.from_config(config.eval)
            if reactive
            else None
        ),
    )


def agent_modes(eval_config) -> tuple[str, ...]:
  """The agent behaviours `config.eval.closed_loop_agents` asks to simulate:
  ("log_replay",), ("reactive",) or both, log replay first."""
  mode = eval_config.closed_loop_agents
  if mode not in AGENT_MODES:
    raise ValueError(
        f"config.eval.closed_loop_agents={mode!r}: expected one of "
        f"{AGENT_MODES}"
    )
  return ("log_replay", "reactive") if mode == "both" else (mode,)


@flax.struct.dataclass
class RolloutState:
  """Per-scene state of a rollout; fields (...) over the scene batch.

  Attributes:
    pose: (..., 3) simulated ego pose in the scene frame.
    frame: (...) int32 frame the ego is at.
    reason: (...) int32 `StopReason` (RUNNING while the scene goes on).
    steps: (...) int32 simulated steps so far.
    distance_m: (...) distance driven [m].
    max_deviation_m: (...) largest distance to the expert path so far [m].
    collision_type: (...) int32 `collision.CollisionType` of the stopping crash.
    collision_track_id: (...) int32 track id of the agent hit (-1 if none).
    collision_ego_speed_mps: (...) ego speed over the stopping collision's step
      (0 if none).
    collision_expert_speed_mps: (...) the expert's logged speed over that step.
    ego_velocity: (..., 2) ego velocity over the last step [m/s] (the logged
      one at the start).
    driven_xy: (..., F, 2) the ego path as driven: simulated centres up to
      `frame`, the log elsewhere.
    driven_yaw: (..., F) headings of the same path.
    agents: `reactive_agents.AgentState` (...): the agents as simulated (the
      log itself with log replay).
  """

  pose: jnp.ndarray
  frame: jnp.ndarray
  reason: jnp.ndarray
  steps: jnp.ndarray
  distance_m: jnp.ndarray
  max_deviation_m: jnp.ndarray
  collision_type: jnp.ndarray
  collision_track_id: jnp.ndarray
  collision_ego_speed_mps: jnp.ndarray
  collision_expert_speed_mps: jnp.ndarray
  ego_velocity: jnp.ndarray
  driven_xy: jnp.ndarray
  driven_yaw: jnp.ndarray
  agents: reactive_agents.AgentState

  @property
  def running(self):
    return self.reason == StopReason.RUNNING


@flax.struct.dataclass
class Rollout:
  """A finished batch of rollouts.

  Attributes:
    final: `RolloutState` (S,) after the last step; reason is never RUNNING.
    poses: (S, K, 3) ego pose after each of the K scan steps.
    pose_valid: (S, K) bool, the step was simulated.
    scene_steps: (S,) int32 steps each scene has from the start frame to its
      last frame, within the step budget (simulated or not).
  """

  final: RolloutState
  poses: jnp.ndarray
  pose_valid: jnp.ndarray
  scene_steps: jnp.ndarray


def reference_deviation(
    position, ego_xy, frame_valid, frame, window_frames: int
):
  """Distance from `position` to the logged ego path of one scene.

  Args:
    position: (2,) point in the scene frame.
    ego_xy: (F, 2) logged ego centres.
    frame_valid: (F,) bool real frames.
    frame: () int current frame.
    window_frames: static; -1 = every frame, w >= 0 = frames within +-w.

  Returns:
    () distance [m] to the nearest point of the polyline through the centres of
    the frames kept (segments between consecutive kept frames, and the centres
    themselves so that a single kept frame still counts). inf if none is kept.
  """
  frames = jnp.arange(ego_xy.shape[0])
  kept = frame_valid
  if window_frames >= 0:
    kept = kept & (jnp.abs(frames - frame) <= window_frames)
  start, end = ego_xy[:-1], ego_xy[1:]
  segment = end - start
  length2 = jnp.sum(segment * segment, -1)
  along = jnp.sum((position - start) * segment, -1) / jnp.maximum(
      length2, 1e-12
  )
  nearest = start + jnp.clip(along, 0.0, 1.0)[:, None] * segment
  to_segment = jnp.linalg.norm(position - nearest, axis=-1)
  to_segment = jnp.where(kept[:-1] & kept[1:], to_segment, jnp.inf)
  to_point = jnp.where(
      kept, jnp.linalg.norm(position - ego_xy, axis=-1), jnp.inf
  )
  return jnp.minimum(to_segment.min(), to_point.min())


def logged_ego_velocity(scene: structs.SceneLog, frame):
  """(2,) the expert's velocity over the step into `frame` (into frame 1 at
  frame 0) of an unbatched scene [m/s]."""
  into = jnp.maximum(frame, 1)
  return (scene.ego_xy[into] - scene.ego_xy[into - 1]) * structs.FRAME_RATE_HZ


def scene_steps(scene: structs.SceneLog, params: "ClosedLoopParams"):
  """(...) int32 steps a scene has in a rollout, simulated or not: from the
  start frame to its last real frame, at most the step budget."""
  return jnp.clip(
      jnp.asarray(scene.num_frames) - 1 - params.start_frame,
      0,
      params.max_steps,
  ).astype(jnp.int32)


def initial_state(
    scene: structs.SceneLog,
    start_frame: int,
    paths: reactive_agents.LoggedPaths | None = None,
) -> RolloutState:
  """State of an unbatched scene at its logged pose at `start_frame`; `paths`
  is its `reactive_agents.logged_paths` (computed here if None)."""
  if paths is None:
    paths = reactive_agents.logged_paths(scene)
  return RolloutState(
      pose=samples_lib.logged_ego_pose(scene, start_frame).astype(jnp.float32),
      frame=jnp.int32(start_frame),
      reason=jnp.int32(StopReason.RUNNING),
      steps=jnp.int32(0),
      distance_m=jnp.float32(0.0),
      max_deviation_m=jnp.float32(0.0),
      collision_type=jnp.int32(collision.CollisionType.NONE),
      collision_track_id=jnp.int32(-1),
      collision_ego_speed_mps=jnp.float32(0.0),
      collision_expert_speed_mps=jnp.float32(0.0),
      ego_velocity=logged_ego_velocity(scene, start_frame).astype(jnp.float32),
      driven_xy=jnp.asarray(scene.ego_xy, jnp.float32),
      driven_yaw=jnp.asarray(scene.ego_yaw, jnp.float32),
      agents=reactive_agents.initial_agents(scene, paths, start_frame),
  )


def driven_scene(
    scene: structs.SceneLog, state: RolloutState
) -> structs.SceneLog:
  """The scene with its ego path replaced by the path driven so far and its
  agents by the agents as simulated. Shapes kept."""
  return scene.replace(
      ego_xy=state.driven_xy,
      ego_yaw=state.driven_yaw,
      agent_xy=state.agents.xy,
      agent_yaw=state.agents.yaw,
      agent_velocity=state.agents.velocity,
  )


def advance(
    scene: structs.SceneLog,
    state: RolloutState,
    predicted,
    params: ClosedLoopParams,
    paths: reactive_agents.LoggedPaths | None = None,
) -> RolloutState:
  """One step of an unbatched scene given the policy's prediction.

  A step goes from frame f to f + 1 and is checked at the pose it arrives at:

  * collision: the ego box overlaps the box of any agent valid at f + 1
    (`collision.ego_agent_collisions`). Every agent the AV-grade perception
    reports counts, whatever its class and however late it appears. (l5kit's
    simulator can drop agents that appear after the start, "disable new agents",
    and only checks the agents it simulates; here nothing is dropped.)
  * off reference: the distance from the ego centre to the logged expert path is
    more than `max_deviation_m`. The path is the polyline through the logged ego
    centres; with `reference_window_frames = -1` all of the scene's frames count
    (l5kit's distance-to-reference validator, which measures where perception
    was recorded, not whether the ego keeps pace: a stopped ego never leaves
    it); with w >= 0 only frames within f + 1 +- w, so falling far behind also
    counts.
  * end: f + 1 is the scene's last frame or the step budget is spent.

  A scene stops at its first collision or off-reference step (collision wins
  when both happen at once); the step that stops it is counted as simulated.

  Args:
    scene: unbatched `SceneLog`.
    state: unbatched `RolloutState` at frame f.
    predicted: (T, 3) poses predicted in the frame of `state.pose`.
    params: static rollout settings.
    paths: the scene's `reactive_agents.logged_paths`, read by reactive agents;
      computed here if None. They depend on the log only, and computing them
      costs more than the agents' step (F x A gathers), so `rollout` does it
      once per scene, not once per step.

  Returns:
    The state at f + 1 if the scene was running and f + 1 is a real frame;
    otherwise the state unchanged except that a running scene at its last frame
    is marked END.
  """
  last_frame = scene.ego_yaw.shape[0] - 1
  next_frame = jnp.minimum(state.frame + 1, last_frame)
  moves = state.running & (state.frame + 1 < scene.num_frames)
  next_pose = geometry.compose(state.pose, predicted[0])
  ego_velocity = (next_pose[:2] - state.pose[:2]) * structs.FRAME_RATE_HZ

  if params.reactive is None:
    agents = state.agents
    agent_pose = jnp.concatenate(
        [scene.agent_xy[next_frame], scene.agent_yaw[next_frame][:, None]], -1
    )
  else:
    # Agents react to the ego and each other at f, as the ego reacted to them.
    frame = next_frame - 1
    if paths is None:
      paths = reactive_agents.logged_paths(scene)
    progress, speed, agent_pose, agent_velocity = reactive_agents.step_agents(
        scene,
        paths,
        state.agents,
        frame,
        state.pose,
        state.ego_velocity,
        logged_ego_velocity(scene, frame),
        params.reactive,
    )
    agents = reactive_agents.write_frame(
        state.agents,
        next_frame,
        progress,
        speed,
        agent_pose,
        agent_velocity,
        moves,
    )
  ego_extent = jnp.array(
      [structs.EGO_LENGTH_M, structs.EGO_WIDTH_M], jnp.float32
  )
  collided, agent, kind = collision.first_contact(
      collision.ego_agent_collisions(
          next_pose,
          ego_extent,
          agent_pose,
          scene.agent_extent[next_frame],
          scene.agent_valid[next_frame],
      )
  )
  ego_speed = jnp.linalg.norm(ego_velocity)
  expert_speed = (
      jnp.linalg.norm(scene.ego_xy[next_frame] - scene.ego_xy[next_frame - 1])
      * structs.FRAME_RATE_HZ
  )
  deviation = reference_deviation(
      next_pose[:2],
      scene.ego_xy,
      scene.frame_valid,
      next_frame,
      params.reference_window_frames,
  )
  off_reference = deviation > params.max_deviation_m
  reason = jnp.where(
      collided,
      StopReason.COLLISION,
      jnp.where(off_reference, StopReason.OFF_REFERENCE, StopReason.RUNNING),
  )
  ended = state.running & ~moves

  def pick(new, old):
    return jnp.where(moves, new, old)

  return RolloutState(
      pose=pick(next_pose, state.pose),
      frame=pick(next_frame, state.frame).astype(jnp.int32),
      reason=jnp.where(
          ended, StopReason.END, pick(reason, state.reason)
      ).astype(jnp.int32),
      steps=state.steps + moves.astype(jnp.int32),
      distance_m=state.distance_m
      + jnp.where(moves, jnp.linalg.norm(next_pose[:2] - state.pose[:2]), 0.0),
      max_deviation_m=pick(
          jnp.maximum(state.max_deviation_m, deviation), state.max_deviation_m
      ),
      collision_type=pick(kind, state.collision_type).astype(jnp.int32),
      collision_track_id=pick(
          jnp.where(collided, scene.agent_track_id[agent], -1),
          state.collision_track_id,
      ).astype(jnp.int32),
      collision_ego_speed_mps=pick(
          jnp.where(collided, ego_speed, 0.0), state.collision_ego_speed_mps
      ),
      collision_expert_speed_mps=pick(
          jnp.where(collided, expert_speed, 0.0),
          state.collision_expert_speed_mps,
      ),
      ego_velocity=pick(ego_velocity, state.ego_velocity),
      driven_xy=state.driven_xy.at[next_frame].set(
          pick(next_pose[:2], state.driven_xy[next_frame])
      ),
      driven_yaw=state.driven_yaw.at[next_frame].set(
          pick(next_pose[2], state.driven_yaw[next_frame])
      ),
      agents=agents,
  )


def finish(state: RolloutState) -> RolloutState:
  """Marks scenes still running when the step budget ran out as END. (...)."""
  return state.replace(
      reason=jnp.where(state.running, StopReason.END, state.reason).astype(
          jnp.int32
      )
  )


def rollout_step(
    policy: Callable,
    scenes: structs.SceneLog,
    state: RolloutState,
    params: ClosedLoopParams,
    paths: reactive_agents.LoggedPaths | None = None,
) -> RolloutState:
  """One step of a batch of scenes (S,): build samples, plan, advance.

  Stopped scenes still get a sample and a prediction (fixed shapes); `advance`
  ignores them. `paths`: the scenes' `reactive_agents.logged_paths` (S,), or
  None to compute them in `advance`.
  """
  build = functools.partial(samples_lib.build_sample, shape=params.sample_shape)
  samples = jax.vmap(build)(
      jax.vmap(driven_scene)(scenes, state), state.frame, state.pose
  )
  predicted = policy(samples)
  return jax.vmap(advance, in_axes=(0, 0, 0, None, 0))(
      scenes, state, predicted, params, paths
  )


# Steps simulated between checks that some scene still runs: the rollout stops
# once every scene of the batch has collided, strayed or ended, which for a
# weak planner is long before the longest scene's end.
STEPS_PER_CHECK = 8


def rollout(
    policy: Callable, scenes: structs.SceneLog, params: ClosedLoopParams
) -> Rollout:
  """Closed-loop rollout of a batch of scenes (S, ...) of equal padded shapes.

  Steps run in chunks of `STEPS_PER_CHECK` (a `lax.scan` each) inside a
  `lax.while_loop` that stops when no scene runs. A stopped scene's state no
  longer changes (`advance`), so the steps left out would have repeated its
  final pose and step count: they are filled in so, and the result equals a
  scan over all `params.max_steps`.

  Args:
    policy: batched samples (S, ...) -> (S, T, 3) (see `policies`).
    scenes: `SceneLog` batched over S scenes.
    params: static settings.

  Returns:
    `Rollout` with the final states and the simulated ego poses.
  """
  # Loop invariants, once per scene: XLA does not hoist them out of the loop.
  paths = jax.vmap(reactive_agents.logged_paths)(scenes)
  start = jax.vmap(initial_state, in_axes=(0, None, 0))(
      scenes, params.start_frame, paths
  )
  if params.reactive is None:
    paths = None  # log replay reads no path
  chunk = max(1, min(STEPS_PER_CHECK, params.max_steps))
  num_chunks = -(-params.max_steps // chunk)

  def body(state, step):
    # The last chunk may reach past the budget: those steps leave the state.
    state = jax.lax.cond(
        step < params.max_steps,
        lambda s: rollout_step(policy, scenes, s, params, paths),
        lambda s: s,
        state,
    )
    # A pose is part of the path if its step was simulated: steps went up.
    return state, (state.pose, state.steps)

  def run_chunk(carry):
    state, poses, steps, index = carry
    at = index * chunk
    state, (chunk_poses, chunk_steps) = jax.lax.scan(
        body, state, at + jnp.arange(chunk, dtype=jnp.int32)
    )
    poses = jax.lax.dynamic_update_slice_in_dim(poses, chunk_poses, at, axis=0)
    steps = jax.lax.dynamic_update_slice_in_dim(steps, chunk_steps, at, axis=0)
    return state, poses, steps, index + 1

  def some_scene_runs(carry):
    state, _, _, index = carry
    return (index < num_chunks) & jnp.any(state.running)

  size = num_chunks * chunk
  poses = jnp.zeros((size,) + start.pose.shape, start.pose.dtype)
  steps = jnp.zeros((size,) + start.steps.shape, start.steps.dtype)
  final, poses, steps, done = jax.lax.while_loop(
      some_scene_runs, run_chunk, (start, poses, steps, jnp.int32(0))
  )
  # Steps after the loop stopped: every scene frozen at its final state.
  left_out = (jnp.arange(size) >= done * chunk)[:, None]
  poses = jnp.where(left_out[..., None], final.pose[None], poses)[
      : params.max_steps
  ]
  steps = jnp.where(left_out, final.steps[None], steps)[: params.max_steps]
  steps = steps.T  # (S, K)
  previous = jnp.concatenate([jnp.zeros_like(steps[:, :1]), steps[:, :-1]], 1)
  return Rollout(
      final=finish(final),
      poses=poses.transpose(1, 0, 2),
      pose_valid=steps > previous,
      scene_steps=scene_steps(scenes, params),
  )


def rollout_full_scan(
    policy: Callable, scenes: structs.SceneLog, params: ClosedLoopParams
) -> Rollout:
  """`rollout` as one `lax.scan` over all `params.max_steps` steps, stopped
  scenes included: what the early exit of `rollout` must equal bit for bit
  (tests and benchmarks/bench_closed_loop.py compare them). Same arguments."""
  paths = jax.vmap(reactive_agents.logged_paths)(scenes)
  start = jax.vmap(initial_state, in_axes=(0, None, 0))(
      scenes, params.start_frame, paths
  )
  if params.reactive is None:
    paths = None

  def body(state, _):
    state = rollout_step(policy, scenes, state, params, paths)
    return state, (state.pose, state.steps)

  final, (poses, steps) = jax.lax.scan(
      body, start, None, length=params.max_steps
  )
  steps = steps.T  # (S, K)
  previous = jnp.concatenate([jnp.zeros_like(steps[:, :1]), steps[:, :-1]], 1)
  return Rollout(
      final=finish(final),
      poses=poses.transpose(1, 0, 2),
      pose_valid=steps > previous,
      scene_steps=scene_steps(scenes, params),
  )


class _Queue(NamedTuple):
  """Loop state of `rollout_queue`: S slots over a queue of Q scenes.

  Attributes:
    scenes: `SceneLog` (S, ...) the scene each slot drives.
    paths: `reactive_agents.LoggedPaths` (S, ...) of those scenes.
    state: `RolloutState` (S,).
    position: (S,) int32 queue position of each slot's scene; Q: idle.
    step: (S,) int32 steps the slot has taken in its scene.
    next_position: () int32 the next queue position to load.
    final: `RolloutState` (Q,) each scene's state once it is done.
    poses: (Q, K, 3) ego pose after each step of each scene.
    steps: (Q, K) int32 `RolloutState.steps` after each step.
    recorded: (Q,) int32 steps recorded per scene (the rest repeat `final`).
  """

  scenes: structs.SceneLog
  paths: reactive_agents.LoggedPaths
  state: RolloutState
  position: jnp.ndarray
  step: jnp.ndarray
  next_position: jnp.ndarray
  final: RolloutState
  poses: jnp.ndarray
  steps: jnp.ndarray
  recorded: jnp.ndarray


def rollout_queue(
    policy: Callable,
    scenes: structs.SceneLog,
    valid,
    params: ClosedLoopParams,
    slots: int,
) -> Rollout:
  """`rollout` of every valid scene of a queue (Q, ...) on `slots` slots.

  A batch rollout runs until its longest scene stops, and a slot whose scene
  has collided or strayed computes nothing of use: on the study's validation
  scenes 60 % of a batch's slot-steps were such (a weak planner stops early).
  Here a slot whose scene is done (stopped, or out of steps) takes the next
  scene of the queue at the next step, so the policy's batch stays full until
  the queue runs dry.

  Each scene's rollout is `rollout`'s at a batch of `slots` scenes, bit for bit
  where the policy's prediction for a sample does not depend on the other
  samples of its batch or on its place in it (true of the planners here, see
  tests/evaluation/test_rollout_queue.py): a scene sees the same steps in
  whichever slot and next to whichever scenes it runs.

  Args:
    policy: batched samples (S, ...) -> (S, T, 3).
    scenes: `SceneLog` (Q, ...) of equal padded shapes.
    valid: (Q,) bool; invalid scenes are never simulated (their results are
      their start states).
    params: static settings.
    slots: static S, the policy's batch (at most Q).

  Returns:
    `Rollout` (Q,), as `rollout` would give for the same scenes.
  """
  start, run_chunk, some_slot_runs, result = _queue_program(
      policy, scenes, valid, params, slots
  )
  return result(jax.lax.while_loop(some_slot_runs, run_chunk, start))


def _queue_program(
    policy: Callable,
    scenes: structs.SceneLog,
    valid,
    params: ClosedLoopParams,
    slots: int,
):
  """The pieces of `rollout_queue` (same arguments), so that its loop can
  also run a few chunks per call (`make_queue_stepper`).

  Returns:
    (start `_Queue`, run_chunk(queue) -> queue after `STEPS_PER_CHECK` steps,
    some_slot_runs(queue) -> () bool, result(queue) -> `Rollout` (Q,)).
  """
  count = scenes.scene_index.shape[0]
  slots = min(slots, count)
  horizon = params.max_steps
  # What an invalid scene's result is (it never loads into a slot).
  starts = jax.vmap(initial_state, in_axes=(0, None))(
      scenes, params.start_frame
  )
  valid = jnp.asarray(valid, bool)
  # Queue positions: the valid scenes in order; the invalid ones never load.
  order = jnp.argsort(~valid, stable=True).astype(jnp.int32)
  num_valid = valid.sum().astype(jnp.int32) if horizon > 0 else 0

  def scene_at(position):
    """Queue index (S,) of the scenes at queue positions (S,); Q if idle."""
    return jnp.where(
        position < count, order[jnp.minimum(position, count - 1)], count
    )

  def slot_scenes(index):
    """Scenes at queue indices (S,), their paths and start states.

    Paths and start states are computed over the S slots, as `rollout`
    computes them over its batch of S: over all Q scenes their float
    rounding can differ (one agent speed of 4 scenes by 2e-7, against batches
    of 2), and with reactive agents a closed loop carries that on.
    """
    picked = jax.tree.map(lambda x: x[jnp.minimum(index, count - 1)], scenes)
    paths = jax.vmap(reactive_agents.logged_paths)(picked)
    state = jax.vmap(initial_state, in_axes=(0, None, 0))(
        picked, params.start_frame, paths
    )
    return picked, paths, state

  def load(queue: _Queue, refill) -> _Queue:
    """The slots marked in `refill` (S,) start the scene at their position."""
    picked, paths, state = slot_scenes(scene_at(queue.position))

    def pick(new, old):
      shape = refill.shape + (1,) * (new.ndim - 1)
      return jnp.where(refill.reshape(shape), new, old)

    fresh = lambda tree, old: jax.tree.map(pick, tree, old)
    return queue._replace(
        scenes=fresh(picked, queue.scenes),
        paths=fresh(paths, queue.paths),
        state=fresh(state, queue.state),
        step=jnp.where(refill, 0, queue.step),
    )

  def body(queue: _Queue, _):
    active = queue.position < count
    state = rollout_step(
        policy,
        queue.scenes,
        queue.state,
        params,
        None if params.reactive is None else queue.paths,
    )
    index = scene_at(queue.position)  # Q (dropped writes) where idle
    poses = queue.poses.at[index, queue.step].set(state.pose, mode="drop")
    steps = queue.steps.at[index, queue.step].set(state.steps, mode="drop")
    step = queue.step + 1
    done = active & (~state.running | (step >= horizon))
    finished = jnp.where(done, index, count)
    final = jax.tree.map(
        lambda f, s: f.at[finished].set(s, mode="drop"), queue.final, state
    )
    # Done slots take the next positions in slot order; past the last valid
    # scene a slot is idle.
    taken = queue.next_position + jnp.cumsum(done) - 1
    position = jnp.where(
        done, jnp.where(taken < num_valid, taken, count), queue.position
    )
    queue = queue._replace(
        state=state,
        position=position,
        step=step,
        next_position=queue.next_position + done.sum().astype(jnp.int32),
        final=final,
        poses=poses,
        steps=steps,
        recorded=queue.recorded.at[finished].set(step, mode="drop"),
    )
    refill = done & (position < count)
    queue = jax.lax.cond(
        jnp.any(refill), lambda q: load(q, refill), lambda q: q, queue
    )
    return queue, None

  def some_slot_runs(queue: _Queue):
    return jnp.any(queue.position < count)

  def run_chunk(queue: _Queue):
    return jax.lax.scan(body, queue, None, length=STEPS_PER_CHECK)[0]

  first = jnp.arange(slots, dtype=jnp.int32)
  position = jnp.where(first < num_valid, first, count)
  first_scenes, first_paths, first_state = slot_scenes(scene_at(position))
  start = _Queue(
      scenes=first_scenes,
      paths=first_paths,
      state=first_state,
      position=position,
      step=jnp.zeros((slots,), jnp.int32),
      next_position=jnp.minimum(num_valid, slots).astype(jnp.int32),
      final=starts,
      poses=jnp.zeros((count, horizon, 3), starts.pose.dtype),
      steps=jnp.zeros((count, horizon), jnp.int32),
      recorded=jnp.zeros((count,), jnp.int32),
  )

  def result(queue: _Queue) -> Rollout:
    # Steps after a scene was done: it stays at its final state.
    left_out = jnp.arange(horizon)[None, :] >= queue.recorded[:, None]
    final = queue.final
    poses = jnp.where(left_out[..., None], final.pose[:, None], queue.poses)
    steps = jnp.where(left_out, final.steps[:, None], queue.steps)
    previous = jnp.concatenate([jnp.zeros_like(steps[:, :1]), steps[:, :-1]], 1)
    return Rollout(
        final=finish(final),
        poses=poses,
        pose_valid=steps > previous,
        scene_steps=scene_steps(scenes, params),
    )

  return start, run_chunk, some_slot_runs, result


# Chunks of `STEPS_PER_CHECK` steps a `make_queue_stepper` call runs before
# it returns to the host to report progress: 32 steps of 8+ scenes are far
# longer than a call's dispatch.
CHUNKS_PER_CALL = 4


def make_queue_stepper(
    policy: Callable,
    params: ClosedLoopParams,
    slots: int,
    chunks_per_call: int = CHUNKS_PER_CALL,
):
  """`rollout_queue` as a loop of jitted calls, reporting between them.

  The queue's loop state stays on the device between calls; each call runs up
  to `chunks_per_call` chunks of its `lax.while_loop`, the same steps in the
  same order, so the `Rollout` is `rollout_queue`'s.

  Returns:
    run(scenes (Q, ...), valid (Q,), on_done) -> `Rollout` (Q,), calling
    on_done(scenes finished so far, an int) after every call.
  """

  # The policy is an argument of the jitted calls (`policies.as_pytree`),
  # used or not: where its leaves are arrays committed to a device, so are
  # the outputs of every call, and `resume` sees one kind of queue (a queue
  # of uncommitted arrays from `begin` made it compile twice).
  policy = policies.as_pytree(policy)

  def program(policy, scenes, valid):
    return _queue_program(policy, scenes, valid, params, slots)

  @jax.jit
  def begin(policy, scenes, valid):
    return program(policy, scenes, valid)[0]

  @jax.jit
  def resume(policy, scenes, valid, queue):
    _, run_chunk, some_slot_runs, _ = program(policy, scenes, valid)

    def more(carry):
      queue, calls = carry
      return (calls < chunks_per_call) & some_slot_runs(queue)

    def chunk(carry):
      queue, calls = carry
      return run_chunk(queue), calls + 1

    queue, _ = jax.lax.while_loop(more, chunk, (queue, jnp.int32(0)))
    return queue, some_slot_runs(queue), jnp.sum(queue.recorded > 0)

  @jax.jit
  def end(policy, scenes, valid, queue):
    return program(policy, scenes, valid)[3](queue)

  def run(scenes, valid, on_done):
    queue = begin(policy, scenes, valid)
    running = True
    while running:
      queue, running, done = resume(policy, scenes, valid, queue)
      running = bool(running)
      on_done(int(done))
    return end(policy, scenes, valid, queue)

  return run


def _split_over_devices(whole, mesh: jax.sharding.Mesh | None, per_device=None):
  """`whole` (arrays batched over their first dim -> the same) jitted, and on
  a CPU mesh of several devices `per_device` (default `whole`) run on each
  device's part of the batch (`shard_map`); a batch the mesh does not divide
  runs `whole`. Used by `make_rollout_fn`."""
  run_whole = jax.jit(whole)
  if mesh is None or mesh.size == 1:
    return run_whole
  split = jax.sharding.PartitionSpec(mesh.axis_names)
  # check_vma=False: the start state's constant fields (frame, steps, ...)
  # are the same on every device, and nothing in a rollout crosses devices.
  run_split = jax.jit(
      jax.shard_map(
          per_device or whole,
          mesh=mesh,
          in_specs=split,
          out_specs=split,
          check_vma=False,
      )
  )

  def run(*batches):
    if np.shape(jax.tree.leaves(batches)[0])[0] % mesh.size:
      return run_whole(*batches)
    return run_split(*batches)

  return run


def make_rollout_fn(
    policy: Callable,
    params: ClosedLoopParams,
    mesh: jax.sharding.Mesh | None = None,
    slots: int | None = None,
):
  """A jitted closed-loop rollout for one policy and settings.

  With `slots` None: `rollout`, scenes (S, ...) -> Rollout. With `slots` S:
  `rollout_queue`, (scenes (Q, ...), valid (Q,)) -> Rollout, S scenes at a
  time.

  mesh: a CPU mesh of several devices to split the scenes over: each device
  rolls out its own scenes (`shard_map`; a queue's `slots` are shared out
  too), stopping once they have all stopped (in one global jit the loops of
  all scenes run on one device). 2 host devices ran the benchmark's 8 scenes
  1.2-1.7x faster, 4 devices 1.6x. The rollouts are the same up to float
  rounding, not to the bit: the planner's batched forward pass on XLA:CPU
  rounds by batch size (resnet_tiny on 8 samples against the same samples in
  batches of 1: 264 of 96 x 3 outputs differed by up to 1.5e-7; in
  tests/train/test_cpu_mesh.py a batch of 8 split 2 per device moved one pose
  coordinate by 3e-8), and a closed loop carries such differences on. So the
  evaluation workflow keeps one device, and its results do not depend on
  XLA_FLAGS.
  """
  if slots is None:
    return _split_over_devices(
        functools.partial(rollout, policy, params=params), mesh
    )
  queue = functools.partial(rollout_queue, policy, params=params)
  whole = functools.partial(queue, slots=slots)
  if mesh is None or slots % mesh.size:
    # Slots the mesh does not divide: the queue runs whole.
    return jax.jit(whole)
  return _split_over_devices(
      whole, mesh, per_device=functools.partial(queue, slots=slots // mesh.size)
  )


# ---- Metrics -----------------------------------------------------------------


def scene_outcomes(
    final: RolloutState, scene_index, steps_in_scene
) -> list[dict]:
  """Per-scene records (host) from final states (S,), scene indices (S,) and
  the scenes' steps (S,) (`Rollout.scene_steps`)."""
  final = jax.device_get(final)
  records = []
  for i in range(np.shape(final.reason)[0]):
    kind = collision.CollisionType(int(final.collision_type[i])).name.lower()
    ego_speed = float(final.collision_ego_speed_mps[i])
    expert_speed = float(final.collision_expert_speed_mps[i])
    records.append(
        {
            "scene_index": int(np.asarray(scene_index)[i]),
            "stop_reason": StopReason(int(final.reason[i])).name.lower(),
            "steps": int(final.steps[i]),
            "scene_steps": int(np.asarray(steps_in_scene)[i]),
            "stop_frame": int(final.frame[i]),
            "distance_m": float(final.distance_m[i]),
            "max_deviation_m": float(final.max_deviation_m[i]),
            "collision_type": kind,
            "collision_track_id": int(final.collision_track_id[i]),
            "collision_ego_speed_mps": ego_speed,
            "collision_expert_speed_mps": expert_speed,
            "passive_rear": bool(
                kind == "rear"
                and ego_speed < expert_speed - PASSIVE_SPEED_MARGIN_MPS
            ),
        }
    )
  return records


def expert_distances(ego_xy, start_frame: int, steps) -> np.ndarray:
  """(S,) distance [m] the logged expert drives in `steps` (S,) steps from
  `start_frame`, along its logged centres `ego_xy` (S, F, 2) (host)."""
  xy = np.asarray(ego_xy, np.float64)
  step_length = np.linalg.norm(np.diff(xy, axis=1), axis=-1)  # (S, F - 1)
  step = np.arange(step_length.shape[1])
  counted = (step >= start_frame) & (
      step < start_frame + np.asarray(steps)[:, None]
  )
  return np.where(counted, step_length, 0.0).sum(-1)


def with_expert_distances(
    records: list[dict], ego_xy, start_frame: int
) -> list[dict]:
  """`scene_outcomes` records (in the order of the batch's scenes, ego_xy
  (S, F, 2)) with "expert_distance_m" (the expert over the scene's steps, its
  "scene_steps") and "expert_distance_simulated_m" (over the steps simulated).
  """
  whole = expert_distances(
      ego_xy, start_frame, [r["scene_steps"] for r in records]
  )
  simulated = expert_distances(
      ego_xy, start_frame, [r["steps"] for r in records]
  )
  return [
      {
          **r,
          "expert_distance_m": float(w),
          "expert_distance_simulated_m": float(d),
      }
      for r, w, d in zip(records, whole, simulated)
  ]


def reached_end(record: dict) -> bool:
  """Whether a scene counts as reaching its end: it did, or it stopped only
  because a log-replayed agent ran into the slower ego from behind (a passive
  rear collision, which the planner could not have prevented)."""
  return record["stop_reason"] == "end" or (
      record["stop_reason"] == "collision"
      and bool(record.get("passive_rear", False))
  )


def driving_after(record: dict, steps: int) -> bool:
  """Whether a scene was still driving after `steps` simulated steps (a scene
  that counts as reaching its end, `reached_end`, always is; a stopping step
  counts as simulated, so a scene stopped at step `steps` is not)."""
  return reached_end(record) or record["steps"] > steps


def closed_loop_metrics(outcomes: list[dict]) -> dict:
  """Aggregate metrics of per-scene outcomes (`scene_outcomes` records).

  Keys (other code and reports read these names):
    counts: "num_scenes", "completed", "collisions",
      "collisions_{front,side,rear}" (l5kit's types), "off_reference",
      "passive_rear_collisions" (rear, ego slower than the expert),
      "scene_steps" (every step of every scene, simulated or not: the study's
      denominator), "simulated_steps", "distance_m".
    per scene step (the study's rates, the headline): "collision_rate",
      "collision_rate_{front,side,rear}", "off_reference_rate".
    per simulated step: "collision_rate_per_simulated_step",
      "collision_rate_{front,side,rear}_per_simulated_step",
      "off_reference_rate_per_simulated_step".
    per 1000 km driven: "collisions_per_1000km",
      "collisions_{front,side,rear}_per_1000km", "off_reference_per_1000km".
    "passive_rear_collision_share": passive_rear_collisions / collisions.
    completion: "reached" (scenes that count as reaching their end, passive
      rear stops included: `reached_end`) and "completion" (reached /
      num_scenes); "driving_after_5s" (scenes still driving after
      `SHORT_HORIZON_S` of simulated time, `driving_after`) and
      "driving_after_5s_share" (/ num_scenes); "progress" (distance driven /
      the expert's over the scenes' steps) and "progress_simulated" (/ the
      expert's over the steps simulated), NaN for records without the
      expert's distances (`with_expert_distances`).
  An empty denominator gives NaN. `simulate_agent_modes` adds the same keys
  prefixed "reactive_" for reactive agents when both behaviours are run.

  Rates: the study's collision rate is "the total number
  of collisions divided by the total number of steps in the dataset": the
  denominator is every step of every evaluated scene (its "scene steps": the
  steps from the start frame to its last frame, within the step budget), whether
  simulated or not, so a planner whose scenes stop early does not get a smaller
  denominator. Collisions per *simulated* step are kept beside it, named as
  such.

  A rear collision is "passive" when the ego was slower than the expert at that
  step (by more than `PASSIVE_SPEED_MARGIN_MPS`): with log replay the follower
  drives on as logged behind the expert, so these are largely not the planner
  hitting anything.
  """
  simulated = sum(o["steps"] for o in outcomes)
  total = sum(o["scene_steps"] for o in outcomes)
  distance = sum(o["distance_m"] for o in outcomes)

  def count(reason, kind=None):
    return sum(
        o["stop_reason"] == reason
        and (kind is None or o["collision_type"] == kind)
        for o in outcomes
    )

  def ratio(n, d):
    return n / d if d else float("nan")

  def per_1000km(n):
    return n * METRES_PER_1000_KM / distance if distance > 0 else float("nan")

  metrics = {
      "num_scenes": len(outcomes),
      "scene_steps": total,
      "simulated_steps": simulated,
      "distance_m": distance,
      "completed": count("end"),
  }
  collisions, off_reference = count("collision"), count("off_reference")
  metrics.update(
      collisions=collisions,
      collision_rate=ratio(collisions, total),
      collision_rate_per_simulated_step=ratio(collisions, simulated),
      collisions_per_1000km=per_1000km(collisions),
  )
  for kind in ("front", "side", "rear"):
    n = count("collision", kind)
    metrics[f"collisions_{kind}"] = n
    metrics[f"collision_rate_{kind}"] = ratio(n, total)
    metrics[f"collision_rate_{kind}_per_simulated_step"] = ratio(n, simulated)
    metrics[f"collisions_{kind}_per_1000km"] = per_1000km(n)
  metrics.update(
      off_reference=off_reference,
      off_reference_rate=ratio(off_reference, total),
      off_reference_rate_per_simulated_step=ratio(off_reference, simulated),
      off_reference_per_1000km=per_1000km(off_reference),
  )
  passive = sum(
      o["stop_reason"] == "collision" and o["passive_rear"] for o in outcomes
  )
  metrics.update(
      passive_rear_collisions=passive,
      passive_rear_collision_share=ratio(passive, collisions),
  )
  short_steps = int(round(SHORT_HORIZON_S * structs.FRAME_RATE_HZ))
  reached = sum(reached_end(o) for o in outcomes)
  driving = sum(driving_after(o, short_steps) for o in outcomes)

  def expert(key):
    return sum(o.get(key, float("nan")) for o in outcomes)

  metrics.update(
      reached=reached,
      completion=ratio(reached, len(outcomes)),
      **{
          f"driving_after_{SHORT_HORIZON_S:g}s": driving,
          f"driving_after_{SHORT_HORIZON_S:g}s_share": ratio(
              driving, len(outcomes)
          ),
      },
      progress=ratio(distance, expert("expert_distance_m")),
      progress_simulated=ratio(distance, expert("expert_distance_simulated_m")),
  )
  return metrics


# Batches of scenes rolled out as one queue by `simulate`: slots freed by
# stopped scenes take the queue's next scenes (`rollout_queue`). On the study's
# validation runs (36 scenes, 12 per batch) a queue of 4 batches or more
# needed 1.6x fewer slot-steps than batch by batch (median; 1.0-2.2x).
QUEUE_BATCHES = 8


def driven_paths(rollout: Rollout, scene_index, valid) -> dict:
  """{scene index: (n, 3) float32 simulated ego poses (x, y, yaw), scene
  frame, one per simulated step} of the valid scenes of a `Rollout`."""
  poses, kept = jax.device_get((rollout.poses, rollout.pose_valid))
  return {
      int(i): np.asarray(p[k], np.float32)
      for i, p, k, ok in zip(np.asarray(scene_index), poses, kept, valid)
      if ok
  }


def simulate(
    policy: Callable,
    batches: Iterable[tuple[structs.SceneLog, np.ndarray]],
    params: ClosedLoopParams,
    num_batches: int | None = None,
    mesh: jax.sharding.Mesh | None = None,
    queue_batches: int = QUEUE_BATCHES,
    paths: dict | None = None,
) -> tuple[list[dict], dict]:
  """Closed-loop evaluation of many scenes, a batch of S scenes at a time.

  Consecutive batches are rolled out as one queue (`rollout_queue`): a slot
  whose scene stopped takes the next scene, so the policy's batch stays full.
  Each scene's outcome is the one a rollout of its own batch gives.

  The progress bar counts scenes as they finish: on one device the queue runs
  as a few jitted calls (`make_queue_stepper`), the bar updated between them;
  on a mesh it moves once per queue.

  Args:
    policy: batched samples -> (B, T, 3).
    batches: (scenes (S, ...), valid (S,) bool) pairs of equal shapes, e.g. the
      `loader.scene_loader` batches or `scene_batching.batches` of a list;
      invalid (padding) scenes are skipped and dropped from the results.
    params: static settings (one compilation per size of the queues once
      their empty slots are trimmed, `scene_batching.trim_padding`).
    num_batches: batches in `batches`, for the progress bar's total, if the
      iterable has no length.
    mesh: a CPU mesh to split each queue of scenes over (`make_rollout_fn`:
      faster, and the same outcomes up to float rounding only).
    queue_batches: batches per queue (1: batch by batch).
    paths: if given, a dict filled with `driven_paths` of every simulated
      scene (scene index -> (n, 3) poses; a few kB a scene).

  Returns:
    (per-scene outcomes, aggregate metrics of `closed_loop_metrics`).
  """
  runs = {}  # S -> the jitted queue rollout
  outcomes = []
  bar = tqdm.tqdm(total=None, desc="closed loop", unit="scene")
  for scenes, valid, count in scene_batching.queues(batches, queue_batches):
    slots = np.shape(valid)[0] // queue_batches
    if bar.total is None and num_batches is not None:
      bar.total = num_batches * slots  # padding scenes of the last batch too
      bar.refresh()
    if slots not in runs:
      runs[slots] = (
          make_queue_stepper(policy, params, slots)
          if mesh is None
          else make_rollout_fn(policy, params, mesh, slots=slots)
      )
    # Without the empty agent and lane slots: the same outcomes, sooner.
    trimmed = scene_batching.trim_padding(
        scenes,
        params.sample_shape.max_agents,
        params.sample_shape.max_lanes,
    )
    shown = bar.n
    if mesh is None:
      result = runs[slots](
          trimmed,
          valid,
          lambda done, shown=shown: bar.update(shown + done - bar.n),
      )
    else:
      result = runs[slots](trimmed, valid)
    records = with_expert_distances(
        scene_outcomes(result.final, scenes.scene_index, result.scene_steps),
        scenes.ego_xy,
        params.start_frame,
    )
    outcomes += [r for r, keep in zip(records, np.asarray(valid)) if keep]
    if paths is not None:
      paths.update(driven_paths(result, scenes.scene_index, np.asarray(valid)))
    bar.update(shown + count * slots - bar.n)
  bar.close()
  if not outcomes:
    raise ValueError("closed_loop.simulate: no validation scene to simulate")
  return outcomes, closed_loop_metrics(outcomes)


def simulate_agent_modes(
    policy: Callable,
    make_batches: Callable[[], Iterable],
    params: ClosedLoopParams,
    modes: Iterable[str],
    num_batches: int | None = None,
    mesh: jax.sharding.Mesh | None = None,
    paths: dict | None = None,
) -> tuple[dict, dict]:
  """`simulate` once per agent behaviour ("log_replay", "reactive").

  Args:
    policy, num_batches, mesh: as in `simulate`.
    make_batches: () -> a fresh iterable of (scenes, valid) batches.
    params: settings; its `reactive` (needed when `modes` has "reactive")
      drives the reactive mode and is set to None for log replay.
    modes: `agent_modes(config.eval)`.
    paths: if given, filled with {mode: `simulate`'s paths of that mode}.

  Returns:
    ({mode: per-scene outcomes}, metrics): the metrics of the first mode
    unprefixed, those of a second mode (reactive after log replay) prefixed
    "reactive_", and "agents" naming the first mode.
  """
  modes = tuple(modes)
  reactive = params.reactive
  if "reactive" in modes and reactive is None:
    raise ValueError(
        "closed_loop.simulate_agent_modes: reactive agents asked for but "
        "params.reactive is None; build the params with "
        "ClosedLoopParams.from_config(config, num_frames, reactive=True) "
        "(the IDM settings are config.eval.reactive_*)"
    )
  outcomes, metrics = {}, {}
  for i, mode in enumerate(modes):
    mode_params = params._replace(
        reactive=reactive if mode == "reactive" else None
    )
    mode_paths = None if paths is None else paths.setdefault(mode, {})
    outcomes[mode], mode_metrics = simulate(
        policy,
        make_batches(),
        mode_params,
        num_batches,
        mesh,
        paths=mode_paths,
    )
    prefix = "" if i == 0 else f"{mode}_"
    metrics.update({prefix + k: v for k, v in mode_metrics.items()})
  metrics["agents"] = modes[0]
  return outcomes, metrics


def per_scene_counts(outcomes: list[dict]) -> dict:
  """Event counts and step denominators per scene, for resampling scenes.

  Args:
    outcomes: `scene_outcomes` records.

  Returns:
    {"scene_index", "collisions", "off_reference", "simulated_steps",
    "scene_steps", "stop_reason", "passive_rear", "reached", "distance_m",
    "expert_distance_m"}: lists in the order of `outcomes`. "scene_steps" is
    the record's "scene_steps" (all steps of the scene, the study's
    denominator) where the records carry it, else its simulated steps;
    "simulated_steps" is the step a scene stopped at, "stop_reason" why
    ("end", "collision", "off_reference"), "passive_rear" 1 for a passive rear
    collision, "reached" 1 where the scene counts as reaching its end
    (`reached_end`), "distance_m" / "expert_distance_m" the distance driven and
    the expert's over the scene's steps (NaN where a record lacks it).
  """

  nan = float("nan")

  def simulated(record):
    return int(record.get("simulated_steps", record.get("steps", 0)))

  return {
      "scene_index": [int(o["scene_index"]) for o in outcomes],
      "collisions": [int(o["stop_reason"] == "collision") for o in outcomes],
      "off_reference": [
          int(o["stop_reason"] == "off_reference") for o in outcomes
      ],
      "simulated_steps": [simulated(o) for o in outcomes],
      "scene_steps": [
          int(o.get("scene_steps", simulated(o))) for o in outcomes
      ],
      "stop_reason": [str(o["stop_reason"]) for o in outcomes],
      "passive_rear": [int(bool(o.get("passive_rear"))) for o in outcomes],
      "reached": [int(reached_end(o)) for o in outcomes],
      "distance_m": [float(o.get("distance_m", nan)) for o in outcomes],
      "expert_distance_m": [
          float(o.get("expert_distance_m", nan)) for o in outcomes
      ],
  }
