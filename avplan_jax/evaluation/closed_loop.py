"""Closed-loop rollouts: the planner drives the ego through logged scenes.

At every step of a scene the sample is rebuilt at the *simulated* ego pose from
the logged AV-grade agents of that frame (`samples.build_sample`), the policy
predicts T poses, and the ego jumps to the first one (as l5kit's closed loop
does); agents replay their log (they do not react). The ego history the planner
sees is the path it drove (the simulated poses written over the log, as l5kit's
simulator does), so a raster with ego history never shows the expert's past; the
logged path is kept for the off-reference check and the expert future.

A rollout is one `lax.scan` over time of a batch of scenes: the samples of all
scenes are built by `vmap`, the policy sees them as one batch, and the per-scene
bookkeeping is vmapped.

A step goes from frame f to f + 1 and is checked at the pose it arrives at:

* collision: the ego box overlaps the box of any agent valid at f + 1
  (`collision.ego_agent_collisions`). Every agent the AV-grade perception
  reports counts, whatever its class and however late it appears. (l5kit's
  simulator can drop agents that appear after the start, "disable new agents",
  and only checks the agents it simulates; here nothing is dropped.)
* off reference: the distance from the ego centre to the logged expert path is
  more than `max_deviation_m`. The path is the polyline through the logged ego
  centres; with `reference_window_frames = -1` all of the scene's frames count
  (l5kit's distance-to-reference validator, which measures where perception was
  recorded, not whether the ego keeps pace: a stopped ego never leaves it); with
  w >= 0 only frames within f + 1 +- w, so falling far behind also counts.
* end: f + 1 is the scene's last frame or the step budget is spent.

A scene stops at its first collision or off-reference step (collision wins when
both happen at once); the step that stops it is counted as simulated. The study's
collision rate is collisions / simulated steps over all scenes.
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

METRES_PER_1000_KM = 1e6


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
      of the current frame (see the module docstring).
  """

  sample_shape: samples_lib.SampleShape
  start_frame: int
  max_steps: int
  max_deviation_m: float
  reference_window_frames: int = -1

  @classmethod
  def from_config(cls, config, num_frames: int) -> "ClosedLoopParams":
    """Params from `config.eval`/`config.data` for scenes padded to `num_frames`."""
    start = config.eval.closed_loop_start_frame
    if not 0 <= start < num_frames - 1:
      raise ValueError(
          f"config.eval.closed_loop_start_frame={start} leaves no step in scenes "
          f"of {num_frames} frames")
    steps = num_frames - 1 - start
    if config.eval.closed_loop_max_steps > 0:
      steps = min(steps, config.eval.closed_loop_max_steps)
    return cls(
        sample_shape=samples_lib.SampleShape.from_config(config.data),
        start_frame=start, max_steps=steps,
        max_deviation_m=config.eval.max_deviation_m,
        reference_window_frames=config.eval.reference_window_frames)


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
    driven_xy: (..., F, 2) the ego path as driven: simulated centres up to
      `frame`, the log elsewhere.
    driven_yaw: (..., F) headings of the same path.
  """

  pose: jnp.ndarray
  frame: jnp.ndarray
  reason: jnp.ndarray
  steps: jnp.ndarray
  distance_m: jnp.ndarray
  max_deviation_m: jnp.ndarray
  collision_type: jnp.ndarray
  collision_track_id: jnp.ndarray
  driven_xy: jnp.ndarray
  driven_yaw: jnp.ndarray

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
  """

  final: RolloutState
  poses: jnp.ndarray
  pose_valid: jnp.ndarray


def reference_deviation(position, ego_xy, frame_valid, frame, window_frames: int):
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
  along = jnp.sum((position - start) * segment, -1) / jnp.maximum(length2, 1e-12)
  nearest = start + jnp.clip(along, 0.0, 1.0)[:, None] * segment
  to_segment = jnp.linalg.norm(position - nearest, axis=-1)
  to_segment = jnp.where(kept[:-1] & kept[1:], to_segment, jnp.inf)
  to_point = jnp.where(kept, jnp.linalg.norm(position - ego_xy, axis=-1), jnp.inf)
  return jnp.minimum(to_segment.min(), to_point.min())


def initial_state(scene: structs.SceneLog, start_frame: int) -> RolloutState:
  """State of an unbatched scene at its logged pose at `start_frame`."""
  return RolloutState(
      pose=samples_lib.logged_ego_pose(scene, start_frame).astype(jnp.float32),
      frame=jnp.int32(start_frame),
      reason=jnp.int32(StopReason.RUNNING),
      steps=jnp.int32(0),
      distance_m=jnp.float32(0.0),
      max_deviation_m=jnp.float32(0.0),
      collision_type=jnp.int32(collision.CollisionType.NONE),
      collision_track_id=jnp.int32(-1),
      driven_xy=jnp.asarray(scene.ego_xy, jnp.float32),
      driven_yaw=jnp.asarray(scene.ego_yaw, jnp.float32))


def driven_scene(scene: structs.SceneLog, state: RolloutState) -> structs.SceneLog:
  """The scene with its ego path replaced by the path driven so far. Shapes kept."""
  return scene.replace(ego_xy=state.driven_xy, ego_yaw=state.driven_yaw)


def _agent_boxes(scene: structs.SceneLog, frame):
  """Poses (A, 3), extents (A, 2) and validity (A,) of the agents at `frame`."""
  poses = jnp.concatenate(
      [scene.agent_xy[frame], scene.agent_yaw[frame][:, None]], -1)
  return poses, scene.agent_extent[frame], scene.agent_valid[frame]


def advance(scene: structs.SceneLog, state: RolloutState, predicted,
            params: ClosedLoopParams) -> RolloutState:
  """One step of an unbatched scene given the policy's prediction.

  Args:
    scene: unbatched `SceneLog`.
    state: unbatched `RolloutState` at frame f.
    predicted: (T, 3) poses predicted in the frame of `state.pose`.
    params: static rollout settings.

  Returns:
    The state at f + 1 if the scene was running and f + 1 is a real frame;
    otherwise the state unchanged except that a running scene at its last frame
    is marked END.
  """
  last_frame = scene.ego_yaw.shape[0] - 1
  next_frame = jnp.minimum(state.frame + 1, last_frame)
  moves = state.running & (state.frame + 1 < scene.num_frames)
  next_pose = geometry.compose(state.pose, predicted[0])

  boxes = _agent_boxes(scene, next_frame)
  ego_extent = jnp.array([structs.EGO_LENGTH_M, structs.EGO_WIDTH_M], jnp.float32)
  collided, agent, kind = collision.first_contact(
      collision.ego_agent_collisions(next_pose, ego_extent, *boxes))
  deviation = reference_deviation(next_pose[:2], scene.ego_xy, scene.frame_valid,
                                  next_frame, params.reference_window_frames)
  off_reference = deviation > params.max_deviation_m
  reason = jnp.where(collided, StopReason.COLLISION,
                     jnp.where(off_reference, StopReason.OFF_REFERENCE,
                               StopReason.RUNNING))
  ended = state.running & ~moves

  def pick(new, old):
    return jnp.where(moves, new, old)

  return RolloutState(
      pose=pick(next_pose, state.pose),
      frame=pick(next_frame, state.frame).astype(jnp.int32),
      reason=jnp.where(ended, StopReason.END, pick(reason, state.reason)).astype(
          jnp.int32),
      steps=state.steps + moves.astype(jnp.int32),
      distance_m=state.distance_m + jnp.where(
          moves, jnp.linalg.norm(next_pose[:2] - state.pose[:2]), 0.0),
      max_deviation_m=pick(jnp.maximum(state.max_deviation_m, deviation),
                           state.max_deviation_m),
      collision_type=pick(kind, state.collision_type).astype(jnp.int32),
      collision_track_id=pick(
          jnp.where(collided, scene.agent_track_id[agent], -1),
          state.collision_track_id).astype(jnp.int32),
      driven_xy=state.driven_xy.at[next_frame].set(
          pick(next_pose[:2], state.driven_xy[next_frame])),
      driven_yaw=state.driven_yaw.at[next_frame].set(
          pick(next_pose[2], state.driven_yaw[next_frame])),
  )


def finish(state: RolloutState) -> RolloutState:
  """Marks scenes still running when the step budget ran out as END. (...)."""
  return state.replace(reason=jnp.where(state.running, StopReason.END,
                                        state.reason).astype(jnp.int32))


def rollout_step(policy: Callable, scenes: structs.SceneLog, state: RolloutState,
                 params: ClosedLoopParams) -> RolloutState:
  """One step of a batch of scenes (S,): build samples, plan, advance.

  Stopped scenes still get a sample and a prediction (fixed shapes); `advance`
  ignores them.
  """
  build = functools.partial(samples_lib.build_sample, shape=params.sample_shape)
  samples = jax.vmap(build)(jax.vmap(driven_scene)(scenes, state), state.frame,
                            state.pose)
  predicted = policy(samples)
  return jax.vmap(advance, in_axes=(0, 0, 0, None))(scenes, state, predicted,
                                                    params)


def rollout(policy: Callable, scenes: structs.SceneLog,
            params: ClosedLoopParams) -> Rollout:
  """Closed-loop rollout of a batch of scenes (S, ...) of equal padded shapes.

  Args:
    policy: batched samples (S, ...) -> (S, T, 3) (see `policies`).
    scenes: `SceneLog` batched over S scenes.
    params: static settings.

  Returns:
    `Rollout` with the final states and the simulated ego poses.
  """
  start = jax.vmap(initial_state, in_axes=(0, None))(scenes, params.start_frame)

  def body(state, _):
    state = rollout_step(policy, scenes, state, params)
    # A pose is part of the path if its step was simulated: steps went up.
    return state, (state.pose, state.steps)

  final, (poses, steps) = jax.lax.scan(body, start, None, length=params.max_steps)
  steps = steps.T  # (S, K)
  previous = jnp.concatenate([jnp.zeros_like(steps[:, :1]), steps[:, :-1]], 1)
  return Rollout(final=finish(final), poses=poses.transpose(1, 0, 2),
                 pose_valid=steps > previous)


def make_rollout_fn(policy: Callable, params: ClosedLoopParams):
  """`rollout` jitted for one policy and settings: scenes (S, ...) -> Rollout."""
  return jax.jit(functools.partial(rollout, policy, params=params))


# ---- Metrics -----------------------------------------------------------------

def scene_outcomes(final: RolloutState, scene_index) -> list[dict]:
  """Per-scene records (host) from final states (S,) and scene indices (S,)."""
  final = jax.device_get(final)
  records = []
  for i in range(np.shape(final.reason)[0]):
    records.append({
        "scene_index": int(np.asarray(scene_index)[i]),
        "stop_reason": StopReason(int(final.reason[i])).name.lower(),
        "steps": int(final.steps[i]),
        "stop_frame": int(final.frame[i]),
        "distance_m": float(final.distance_m[i]),
        "max_deviation_m": float(final.max_deviation_m[i]),
        "collision_type": collision.CollisionType(
            int(final.collision_type[i])).name.lower(),
        "collision_track_id": int(final.collision_track_id[i]),
    })
  return records


def closed_loop_metrics(outcomes: list[dict]) -> dict:
  """Aggregate metrics of per-scene outcomes (`scene_outcomes` records).

  Counts: "collisions", "collisions_{front,side,rear}", "off_reference",
  "completed". Per simulated step: "collision_rate" (the study's metric),
  "collision_rate_{front,side,rear}", "off_reference_rate". Per 1000 km driven:
  "collisions_per_1000km", "collisions_{kind}_per_1000km",
  "off_reference_per_1000km". An empty denominator gives NaN.
  """
  steps = sum(o["steps"] for o in outcomes)
  distance = sum(o["distance_m"] for o in outcomes)

  def count(reason, kind=None):
    return sum(o["stop_reason"] == reason
               and (kind is None or o["collision_type"] == kind)
               for o in outcomes)

  def per_step(n):
    return n / steps if steps else float("nan")

  def per_1000km(n):
    return n * METRES_PER_1000_KM / distance if distance > 0 else float("nan")

  metrics = {"num_scenes": len(outcomes), "steps": steps, "distance_m": distance,
             "completed": count("end")}
  collisions, off_reference = count("collision"), count("off_reference")
  metrics.update(collisions=collisions, collision_rate=per_step(collisions),
                 collisions_per_1000km=per_1000km(collisions))
  for kind in ("front", "side", "rear"):
    n = count("collision", kind)
    metrics[f"collisions_{kind}"] = n
    metrics[f"collision_rate_{kind}"] = per_step(n)
    metrics[f"collisions_{kind}_per_1000km"] = per_1000km(n)
  metrics.update(off_reference=off_reference,
                 off_reference_rate=per_step(off_reference),
                 off_reference_per_1000km=per_1000km(off_reference))
  return metrics


def simulate(policy: Callable,
             batches: Iterable[tuple[structs.SceneLog, np.ndarray]],
             params: ClosedLoopParams,
             num_batches: int | None = None) -> tuple[list[dict], dict]:
  """Closed-loop evaluation of many scenes, one vmapped rollout per batch.

  Args:
    policy: batched samples -> (B, T, 3).
    batches: (scenes (S, ...), valid (S,) bool) pairs of equal shapes, e.g. the
      `loader.scene_loader` batches or `scene_batching.batches` of a list;
      invalid (padding) scenes are simulated but dropped from the results.
    params: static settings (one compilation for all batches).
    num_batches: length for the progress bar, if the iterable has none.

  Returns:
    (per-scene outcomes, aggregate metrics of `closed_loop_metrics`).
  """
  run = make_rollout_fn(policy, params)
  outcomes = []
  for scenes, valid in tqdm.tqdm(batches, total=num_batches, desc="closed loop",
                                 unit="batch"):
    result = run(scenes)
    records = scene_outcomes(result.final, scenes.scene_index)
    outcomes += [r for r, keep in zip(records, np.asarray(valid)) if keep]
  if not outcomes:
    raise ValueError("closed_loop.simulate: no validation scene to simulate")
  return outcomes, closed_loop_metrics(outcomes)


def per_scene_counts(outcomes: list[dict]) -> dict:
  """Event counts and step denominators per scene, for resampling scenes.

  Args:
    outcomes: `scene_outcomes` records.

  Returns:
    {"scene_index", "collisions", "off_reference", "simulated_steps",
    "scene_steps"}: lists in the order of `outcomes`. "scene_steps" is the
    record's "scene_steps" (all steps of the scene, the study's denominator) where
    the records carry it, else its simulated steps.
  """
  def simulated(record):
    return int(record.get("simulated_steps", record.get("steps", 0)))

  return {
      "scene_index": [int(o["scene_index"]) for o in outcomes],
      "collisions": [int(o["stop_reason"] == "collision") for o in outcomes],
      "off_reference": [int(o["stop_reason"] == "off_reference") for o in outcomes],
      "simulated_steps": [simulated(o) for o in outcomes],
      "scene_steps": [int(o.get("scene_steps", simulated(o))) for o in outcomes],
  }
