"""Reactive agents for closed loop: logged paths, progress by IDM.

With log replay an ego slower than the expert is rear-ended by a logged follower
that cannot see it. Here every logged agent keeps its logged path (the polyline
through its logged centres) but its progress along that path is simulated:

* Free road: it follows its log exactly (same pose, heading and velocity at
  every frame as logged). An agent that has fallen behind its log catches up at
  up to IDM's acceleration and is never ahead of its log: the log is what the
  agent wanted to do, so it is the free-road motion (IDM's free-road term,
  which aims at a desired speed, is replaced by it).
* An obstacle ahead (the ego or another agent in its corridor: `gap_ahead`) or
  a red light's stop line (`gap_to_stop_line`) makes it brake by IDM's
  interaction term, with the desired gap capped by the logged scene's gap
  (`idm_acceleration`), integrated on top of the log's own speed changes
  (`step_agents`).

Every function is pure jnp on one scene (vmapped over scenes by the rollout).
"""

from __future__ import annotations

from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

from avplan_jax import geometry
from avplan_jax.data import structs
from avplan_jax.physics import idm

_MIN_GAP_FOR_DIVISION_M = 1e-3
_MIN_SEGMENT_M = 1e-6
# Consecutive chunks of one lane share their end point (`map_chunks.chunk_lanes`);
# a chunk starting within this of another's end (in x and y) continues it.
_CONTINUATION_M = 0.05
# A stop line binds agents heading within this angle of the lane's direction.
_STOP_LINE_MAX_TURN_RAD = 0.25 * 3.141592653589793
# Stop-line slots per scene (`StopLines`); a signalised junction has 4-12.
MAX_STOP_LINES = 64
_IGNORE_LIGHTS_LABELS = tuple(
    structs.L5_LABEL_INDEX[name] for name in ("PEDESTRIAN", "ANIMAL")
)


class ReactiveParams(NamedTuple):
  """IDM settings of reactive agents (hashable, static in a rollout).

  Built by `from_config`: the IDM values live in `config.eval.reactive_*`
  (configs/base.py) only, so no second set of defaults can drift from them.

  Attributes:
    max_accel_mps2: IDM a_max [m/s^2], also the catching-up acceleration.
    comfortable_brake_mps2: IDM b [m/s^2].
    min_gap_m: IDM s0, the gap kept at standstill [m].
    time_headway_s: IDM T [s].
    lookahead_m: obstacles farther ahead than this gap are ignored [m].
    stop_at_lights: red and yellow stop lines are obstacles (module docstring).
    frame_rate_hz: simulation rate.
  """

  max_accel_mps2: float
  comfortable_brake_mps2: float
  min_gap_m: float
  time_headway_s: float
  lookahead_m: float
  stop_at_lights: bool
  frame_rate_hz: float = structs.FRAME_RATE_HZ  # the data's, not a setting

  @classmethod
  def from_config(cls, eval_config) -> "ReactiveParams":
    """From the `config.eval.reactive_*` fields."""
    return cls(
        max_accel_mps2=eval_config.reactive_max_accel_mps2,
        comfortable_brake_mps2=eval_config.reactive_comfortable_brake_mps2,
        min_gap_m=eval_config.reactive_min_gap_m,
        time_headway_s=eval_config.reactive_time_headway_s,
        lookahead_m=eval_config.reactive_lookahead_m,
        stop_at_lights=eval_config.reactive_stop_at_lights,
    )


@flax.struct.dataclass
class LoggedPaths:
  """The logged path of every agent slot of one scene, for progress lookups.

  Attributes:
    xy: (F, A, 2) logged centres, held over frames where the track is not
      observed (the path does not move there).
    yaw: (F, A) logged headings, held the same way.
    progress: (F, A) arc length [m] along the path at each frame (0 at frame 0,
      non-decreasing).
  """

  xy: jnp.ndarray
  yaw: jnp.ndarray
  progress: jnp.ndarray


def _hold_last_valid(values, valid):
  """values (F, A, ...) with invalid frames replaced by the last valid one (the
  first valid one before it). valid: (F, A)."""
  frames = jnp.arange(valid.shape[0])[:, None]
  latest = jax.lax.cummax(jnp.where(valid, frames, -1), axis=0)  # (F, A)
  first = jnp.argmax(valid, axis=0)  # (A,) first valid frame (0 if none)
  source = jnp.where(latest >= 0, latest, first[None, :])
  index = source.reshape(source.shape + (1,) * (values.ndim - 2))
  return jnp.take_along_axis(values, index, axis=0)


def logged_paths(scene: structs.SceneLog) -> LoggedPaths:
  """`LoggedPaths` of an unbatched scene."""
  xy = _hold_last_valid(
      jnp.asarray(scene.agent_xy, jnp.float32), scene.agent_valid
  )
  yaw = _hold_last_valid(
      jnp.asarray(scene.agent_yaw, jnp.float32), scene.agent_valid
  )
  step = jnp.linalg.norm(xy[1:] - xy[:-1], axis=-1)
  progress = jnp.concatenate([jnp.zeros_like(step[:1]), jnp.cumsum(step, 0)], 0)
  return LoggedPaths(xy=xy, yaw=yaw, progress=progress)


def pose_at_progress(paths: LoggedPaths, progress):
  """Poses (A, 3) on the logged paths at arc lengths progress (A,).

  Linear in position between logged centres and in (wrapped) heading; at a
  standstill in the log (several frames at one arc length) the last of them.
  """
  num_frames = paths.progress.shape[0]
  inner = paths.progress[1 : num_frames - 1]  # (F-2, A)
  segment = jnp.sum(inner <= progress[None, :], axis=0)  # (A,) in [0, F-2]
  take = lambda x, k: jnp.take_along_axis(
      x, k.reshape((1, -1) + (1,) * (x.ndim - 2)), axis=0
  )[0]
  s0, s1 = take(paths.progress, segment), take(paths.progress, segment + 1)
  u = jnp.clip((progress - s0) / jnp.maximum(s1 - s0, _MIN_SEGMENT_M), 0.0, 1.0)
  xy0, xy1 = take(paths.xy, segment), take(paths.xy, segment + 1)
  yaw0, yaw1 = take(paths.yaw, segment), take(paths.yaw, segment + 1)
  xy = xy0 + u[:, None] * (xy1 - xy0)
  yaw = geometry.wrap_angle(yaw0 + u * geometry.wrap_angle(yaw1 - yaw0))
  return jnp.concatenate([xy, yaw[:, None]], -1)


def gap_ahead(
    pose,
    extent,
    obstacle_pose,
    obstacle_extent,
    obstacle_valid,
    obstacle_velocity,
    lookahead_m: float,
):
  """Gap to the nearest obstacle in each agent's corridor and its speed.

  "Ahead" is judged in the agent's current frame: an obstacle counts when its
  centre is ahead (x > 0), its footprint reaches into the agent's width
  (|y| < agent half-width + the obstacle's half-extent across the agent's
  heading) and the gap is within the lookahead. Gap = x - agent half-length -
  the obstacle's half-extent along the agent's heading. On curves this straight
  corridor is an approximation, good at the short gaps where braking matters.

  Args:
    pose: (A, 3) agent poses; extent: (A, 2) their (length, width).
    obstacle_pose: (O, 3), obstacle_extent: (O, 2), obstacle_valid: (A, O) bool
      (per agent, so an agent can be kept from seeing itself),
      obstacle_velocity: (O, 2) scene-frame velocities [m/s].
    lookahead_m: static; farther gaps are ignored.

  Returns:
    gap: (A,) [m] bumper-to-bumper gap along the heading (inf if no obstacle;
      <= 0 when already overlapping).
    lead_speed: (A,) the obstacle's velocity along the agent's heading [m/s]
      (0 if none).
  """
  local = geometry.to_frame(
      obstacle_pose[None, :, :2], pose[:, None, :]
  )  # (A, O, 2)
  turn = obstacle_pose[None, :, 2] - pose[:, None, 2]
  cos, sin = jnp.abs(jnp.cos(turn)), jnp.abs(jnp.sin(turn))
  half_length, half_width = (
      0.5 * obstacle_extent[None, :, 0],
      0.5 * obstacle_extent[None, :, 1],
  )
  along = cos * half_length + sin * half_width
  across = sin * half_length + cos * half_width
  gap = local[..., 0] - 0.5 * extent[:, None, 0] - along
  in_corridor = (
      obstacle_valid
      & (local[..., 0] > 0.0)
      & (jnp.abs(local[..., 1]) < 0.5 * extent[:, None, 1] + across)
      & (gap <= lookahead_m)
  )
  gap = jnp.where(in_corridor, gap, jnp.inf)
  nearest = jnp.argmin(gap, axis=1)  # (A,)
  heading = jnp.stack([jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])], -1)
  lead_speed = jnp.sum(obstacle_velocity[nearest] * heading, -1)
  nearest_gap = jnp.take_along_axis(gap, nearest[:, None], 1)[:, 0]
  return nearest_gap, jnp.where(jnp.isfinite(nearest_gap), lead_speed, 0.0)


def idm_acceleration(speed, gap, lead_speed, gap_cap, params: ReactiveParams):
  """IDM's interaction acceleration with the desired gap capped. Shapes (...).

  An obstacle ahead (the ego or another agent in its corridor, `gap_ahead`)
  makes it brake by IDM's interaction term:
      a = a_max (1 - (s* / gap)^2),
      s* = s0 + max(0, v T + v (v - v_lead) / (2 sqrt(a_max b))),
  with one change that keeps the log a solution: s* is capped by the gap to
  the nearest obstacle in the *logged* scene at the same frame. Real traffic
  keeps gaps shorter than IDM's s* (queues, stop lines), and braking for them
  would move logged agents off a log that was collision-free; with the cap an
  agent brakes only for an obstacle nearer than the log had one. An agent is
  never ahead of its log and never moves backwards; IDM's deceleration is not
  clipped (it brakes as hard as needed, as IDM does).

  Args:
    speed: agent speed [m/s]; gap: gap to the obstacle ahead [m] (inf: none);
    lead_speed: the obstacle's speed along the agent's heading [m/s];
    gap_cap: the largest desired gap [m] (the logged gap; inf: no cap).

  Returns:
    a_max (1 - (clip(s*, 0, gap_cap) / gap)^2); a_max with no obstacle.
  """
  desired = idm.desired_gap(
      speed,
      lead_speed,
      min_gap=params.min_gap_m,
      headway=params.time_headway_s,
      max_accel=params.max_accel_mps2,
      comfortable_brake=params.comfortable_brake_mps2,
      xp=jnp,
      # Overlapping logged boxes give a cap <= 0: then nothing is desired.
      gap_cap=gap_cap,
  )
  return idm.acceleration_without_free_road(
      desired,
      gap,
      max_accel=params.max_accel_mps2,
      min_distance=_MIN_GAP_FOR_DIVISION_M,
      xp=jnp,
  )


@flax.struct.dataclass
class StopLines:
  """The stop lines of a scene map: where its controlled lane stretches end.

  K = min(L, MAX_STOP_LINES) slots; the lines of the chunks nearest the ego's
  path are kept (scene maps list chunks by that distance, `map_chunks.scene_map`).

  Attributes:
    xy: (K, 2) centre of the line (the chunk's last valid cross-section) [m].
    yaw: (K,) direction of travel there [rad].
    half_width: (K,) half the lane width there [m].
    chunk: (K,) int32 the lane chunk the line ends.
    valid: (K,) bool: the slot holds a line (padding otherwise).
    dropped: () int32 lines beyond the K slots (0 when all fit).
  """

  xy: jnp.ndarray
  yaw: jnp.ndarray
  half_width: jnp.ndarray
  chunk: jnp.ndarray
  valid: jnp.ndarray
  dropped: jnp.ndarray


def stop_lines(lanes: structs.MapPolylines, lane_state) -> StopLines:
  """`StopLines` of an unbatched map (L chunks of P points, valid a prefix) and
  its per-frame lane states (F, L). Costs (L, L): done once per scene.

  A line ends a controlled chunk (its state is not NO_LIGHT at some frame: a
  light belongs to its lane in the map) that no controlled chunk continues
  (consecutive chunks of one lane share their end point).
  """
  num_chunks = lanes.lane_valid.shape[0]
  last = jnp.maximum(jnp.sum(lanes.lane_valid, -1) - 1, 1)  # (L,)
  take = lambda x, k: jnp.take_along_axis(x, k[:, None, None], axis=1)[:, 0]
  left, right = take(lanes.lane_left, last), take(lanes.lane_right, last)
  end = 0.5 * (left + right)
  before = 0.5 * (
      take(lanes.lane_left, last - 1) + take(lanes.lane_right, last - 1)
  )
  direction = end - before
  start = lanes.lane_centre[:, 0]
  controlled = lanes.lane_exists & jnp.any(
      lane_state != structs.LaneLightState.NO_LIGHT, axis=0
  )
  # [l, k]: controlled chunk k starts where chunk l ends (per axis, so that
  # XLA fuses it into the reduction without an (L, L, 2) temporary).
  near = (
      lambda i: jnp.abs(end[:, None, i] - start[None, :, i]) < _CONTINUATION_M
  )
  continued = jnp.any(
      near(0)
      & near(1)
      & controlled[None, :]
      & ~jnp.eye(num_chunks, dtype=bool),
      axis=1,
  )
  is_line = controlled & ~continued
  # Per step every agent is checked against every slot: keep a few.
  slots = min(num_chunks, MAX_STOP_LINES)
  chunk = jnp.nonzero(is_line, size=slots, fill_value=0)[0].astype(jnp.int32)
  count = jnp.sum(is_line)
  yaw = jnp.arctan2(direction[:, 1], direction[:, 0])
  return StopLines(
      xy=end[chunk],
      yaw=yaw[chunk],
      half_width=0.5 * jnp.linalg.norm(left - right, axis=-1)[chunk],
      chunk=chunk,
      valid=jnp.arange(slots) < count,
      dropped=jnp.maximum(count - slots, 0).astype(jnp.int32),
  )


def stopping_lines(lines: StopLines, lane_state):
  """(K,) bool: the stop lines whose light says stop (red or yellow) at a
  frame of lane states `lane_state` (L,)."""
  state = lane_state[lines.chunk]
  says_stop = (state == structs.LaneLightState.RED) | (
      state == structs.LaneLightState.YELLOW
  )
  return lines.valid & says_stop


def gap_to_stop_line(
    pose,
    extent,
    speed,
    obeys,
    lines: StopLines,
    stopping,
    params: ReactiveParams,
):
  """Gap from each agent's front to the nearest stop line that stops it.

  Traffic lights: the stop line of a red (or yellow) light ahead on the
  agent's way is a standing obstacle there (lead speed 0, as IDM treats a
  stopped leader); green, unknown and uncontrolled lanes are none. Stop lines
  come from the scene map (`stop_lines`, once per scene): the end of a
  controlled lane chunk (one with a light) that no other controlled chunk
  continues (consecutive chunks of one lane share their end point), binding
  at the frames its light state is red or yellow; the
  project's convention that a controlled lane ends at its stop line
  (`synthetic/city/city_map.py`). A line counts for an agent when it is ahead
  of the agent's front bumper (an agent past it continues), across the agent's
  way (its centre within the lane's half-width of the agent's heading line),
  facing the agent's direction (within 45 degrees) and within the lookahead,
  and only while the agent can still stop before it braking at most
  `comfortable_brake_mps2` (v^2 / (2 b) <= gap); an agent too close to stop
  comfortably drives on. That is the synthetic generator's own yellow rule
  (`synthetic/traffic/vehicles.py`, 3 m/s^2): with a stateless rule, an agent
  that was committed when the light turned stays committed, where an
  unconditional red would make it brake as hard as IDM needs in the junction's
  mouth.
  Pedestrians and animals ignore vehicle lights. Stop lines are obstacles in
  the logged scene too, so the cap above covers them: an agent on schedule
  follows its log whatever the light (a log that crosses on red, e.g. from a
  lane matched to the wrong face in real data, is kept), and a light stops
  only an agent held back by the ego that reaches the line after its log had
  passed it and the light had turned. Real L5 scenes: the same rule applies
  to the lanes the semantic map attaches lights to (`traffic_controls`, the
  lane states from `traffic_light_faces`); that the stop line is at the end of
  those lanes is assumed, not checked on a real map here.

  Args:
    pose: (A, 3) agent poses; extent: (A, 2) their (length, width);
    speed: (A,) their speeds [m/s]; obeys: (A,) bool, the agent obeys lights.
    lines: `stop_lines` of the map; stopping: (K,) `stopping_lines`.
    params: IDM settings (b, lookahead).

  Returns:
    (A,) gap [m] (inf if none): lines ahead of the front bumper, across the
    agent's heading line, facing its way, within the lookahead, and that it
    can still stop before at comfortable braking (module docstring).
  """
  local = geometry.to_frame(lines.xy[None], pose[:, None, :])  # (A, K, 2)
  gap = local[..., 0] - 0.5 * extent[:, None, 0]
  turn = geometry.wrap_angle(lines.yaw[None] - pose[:, None, 2])
  can_stop = speed[:, None] ** 2 <= 2.0 * params.comfortable_brake_mps2 * gap
  binds = (
      stopping[None]
      & obeys[:, None]
      & (gap > 0.0)
      & (gap <= params.lookahead_m)
      & (jnp.abs(local[..., 1]) < lines.half_width[None])
      & (jnp.abs(turn) < _STOP_LINE_MAX_TURN_RAD)
      & can_stop
  )
  return jnp.min(jnp.where(binds, gap, jnp.inf), axis=1)


@flax.struct.dataclass
class AgentState:
  """Simulated agents of one scene.

  Attributes:
    progress: (A,) arc length along the logged path [m].
    speed: (A,) speed along the path over the last step [m/s].
    xy: (F, A, 2), yaw: (F, A), velocity: (F, A, 2): the agents as simulated up
      to the current frame, the log after it (what samples are built from).
    stop_lines: `StopLines` of the scene's map (constant; kept here so that
      the rollout finds them once per scene, not once per step).
  """

  progress: jnp.ndarray
  speed: jnp.ndarray
  xy: jnp.ndarray
  yaw: jnp.ndarray
  velocity: jnp.ndarray
  stop_lines: StopLines


def initial_agents(
    scene: structs.SceneLog,
    paths: LoggedPaths,
    start_frame: int,
    frame_rate_hz: float = structs.FRAME_RATE_HZ,
) -> AgentState:
  """Agents of an unbatched scene on their logs at `start_frame`."""
  # Speed over the step into the start frame (into frame 1 when it is frame 0).
  following = max(start_frame, 1)
  speed = (
      paths.progress[following] - paths.progress[following - 1]
  ) * frame_rate_hz
  return AgentState(
      progress=paths.progress[start_frame],
      speed=speed,
      xy=jnp.asarray(scene.agent_xy, jnp.float32),
      yaw=jnp.asarray(scene.agent_yaw, jnp.float32),
      velocity=jnp.asarray(scene.agent_velocity, jnp.float32),
      stop_lines=stop_lines(scene.map, scene.lane_state),
  )


def step_agents(
    scene: structs.SceneLog,
    paths: LoggedPaths,
    agents: AgentState,
    frame,
    ego_pose,
    ego_velocity,
    logged_ego_velocity,
    params: ReactiveParams,
):
  """Agents from frame f to f + 1 of an unbatched scene, reacting to frame f.

  Integration, per step of dt: v' = v + (the log's change of speed over the
  step) + a dt and the agent moves v' dt, cut at its logged position at the
  next frame. On schedule with a >= 0 that is exactly the log; a slowed agent
  keeps the log's accelerations on top of IDM's, so once free it gains a_max
  per second over its log until it is back on schedule. An agent that is not
  observed at the frame or the next is put back on its log.

  Args:
    scene: the logged scene; paths: its `logged_paths`.
    agents: state at frame `frame` (f).
    frame: () int32 f (f + 1 must be a real frame; the caller masks otherwise).
    ego_pose: (3,) simulated ego pose at f; ego_velocity: (2,) its velocity.
    logged_ego_velocity: (2,) the expert's velocity at f (for the logged gap).
    params: IDM settings.

  Returns:
    (progress (A,), speed (A,), poses (A, 3) and velocities (A, 2) at f + 1).
    Agents on schedule (and those not observed at f + 1) are exactly the log.
  """
  dt = 1.0 / params.frame_rate_hz
  num_agents = scene.agent_valid.shape[-1]
  next_frame = frame + 1
  valid_now = scene.agent_valid[frame]
  extent = scene.agent_extent[frame]
  ego_extent = jnp.array(
      [structs.EGO_LENGTH_M, structs.EGO_WIDTH_M], jnp.float32
  )
  # Obstacles: the ego (slot 0) and every other observed agent.
  sees = jnp.concatenate(
      [
          jnp.ones((num_agents, 1), bool),
          valid_now[None, :] & ~jnp.eye(num_agents, dtype=bool),
      ],
      1,
  )
  obstacle_extent = jnp.concatenate([ego_extent[None], extent], 0)

  def nearest(agent_pose, agent_velocity, ego_pose_, ego_velocity_):
    return gap_ahead(
        agent_pose,
        extent,
        jnp.concatenate([ego_pose_[None], agent_pose], 0),
        obstacle_extent,
        sees,
        jnp.concatenate([ego_velocity_[None], agent_velocity], 0),
        params.lookahead_m,
    )

  pose_now = jnp.concatenate([agents.xy[frame], agents.yaw[frame][:, None]], -1)
  gap, lead_speed = nearest(
      pose_now, agents.velocity[frame], ego_pose, ego_velocity
  )
  logged_pose = jnp.concatenate(
      [scene.agent_xy[frame], scene.agent_yaw[frame][:, None]], -1
  )
  logged_ego = jnp.concatenate(
      [scene.ego_xy[frame], scene.ego_yaw[frame][None]]
  )
  logged_gap, _ = nearest(
      logged_pose, scene.agent_velocity[frame], logged_ego, logged_ego_velocity
  )

  scheduled = paths.progress[next_frame]
  logged_step = scheduled - paths.progress[frame]
  previous_step = (
      paths.progress[jnp.maximum(frame, 1)]
      - paths.progress[jnp.maximum(frame, 1) - 1]
  )
  if params.stop_at_lights:
    # A stop line is a standing obstacle, in the simulated scene and in the
    # logged one (for the cap), judged at the logged speed there, so that an
    # agent on schedule sees exactly what its log saw.
    lines = agents.stop_lines
    stopping = stopping_lines(lines, scene.lane_state[frame])
    obeys = ~jnp.isin(
        scene.agent_label[frame], jnp.array(_IGNORE_LIGHTS_LABELS)
    )
    line_gap = gap_to_stop_line(
        pose_now, extent, agents.speed, obeys, lines, stopping, params
    )
    lead_speed = jnp.where(line_gap < gap, 0.0, lead_speed)
    gap = jnp.minimum(gap, line_gap)
    # On schedule the speed is the log's; taken from the state so that the
    # comparison with v^2 / (2 b) rounds the same on both sides.
    on_schedule = agents.progress == paths.progress[frame]
    logged_speed = jnp.where(on_schedule, agents.speed, previous_step / dt)
    logged_gap = jnp.minimum(
        logged_gap,
        gap_to_stop_line(
            logged_pose, extent, logged_speed, obeys, lines, stopping, params
        ),
    )
  accel = idm_acceleration(agents.speed, gap, lead_speed, logged_gap, params)
  # The log's change of speed plus IDM's: on schedule and unhindered (a >= 0)
  # this reaches the log's next position, where it is cut (never ahead); the
  # speed change of a slowed agent accumulates, so it stops and then catches up.
  log_speed_change = (logged_step - previous_step) / dt
  step = jnp.maximum(
      jnp.minimum(
          scheduled - agents.progress,
          (agents.speed + log_speed_change) * dt + accel * dt * dt,
      ),
      0.0,
  )
  progress = agents.progress + step
  on_log = (progress >= scheduled) | ~scene.agent_valid[next_frame] | ~valid_now
  progress = jnp.where(on_log, scheduled, progress)
  speed = jnp.where(on_log, logged_step, step) / dt

  simulated = pose_at_progress(paths, progress)
  logged_next = jnp.concatenate(
      [scene.agent_xy[next_frame], scene.agent_yaw[next_frame][:, None]], -1
  )
  pose = jnp.where(on_log[:, None], logged_next, simulated)
  heading = jnp.stack([jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])], -1)
  velocity = jnp.where(
      on_log[:, None],
      scene.agent_velocity[next_frame],
      speed[:, None] * heading,
  )
  return progress, speed, pose, velocity


def write_frame(
    agents: AgentState, frame, progress, speed, pose, velocity, moves
) -> AgentState:
  """The state with frame `frame` set to the new agents where `moves` (())."""

  def pick(new, old):
    return jnp.where(moves, new, old)

  return AgentState(
      progress=pick(progress, agents.progress),
      speed=pick(speed, agents.speed),
      xy=agents.xy.at[frame].set(pick(pose[:, :2], agents.xy[frame])),
      yaw=agents.yaw.at[frame].set(pick(pose[:, 2], agents.yaw[frame])),
      velocity=agents.velocity.at[frame].set(
          pick(velocity, agents.velocity[frame])
      ),
      stop_lines=agents.stop_lines,
  )
