"""Cuts per-frame `Sample`s out of a `SceneLog`, as pure jnp.

One function serves every consumer: dataset ingest (vmapped over all frames of a
scene, ego frame = logged pose), closed-loop simulation (ego frame = simulated pose,
inside `lax.scan`) and influence analysis. Selection of the nearest agents and map
elements is a fixed-size `top_k`, so shapes never depend on the data.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from avplan_jax import geometry
from avplan_jax.data import structs


class SampleShape(NamedTuple):
  """Static sizes of a sample: H, T, N, M and C of `structs.Sample`."""

  history_frames: int
  future_frames: int
  max_agents: int
  max_lanes: int
  max_crosswalks: int

  @classmethod
  def from_config(cls, data_config) -> "SampleShape":
    return cls(
        history_frames=data_config.history_frames,
        future_frames=data_config.future_frames,
        max_agents=data_config.max_agents,
        max_lanes=data_config.max_lanes,
        max_crosswalks=data_config.max_crosswalks,
    )


def logged_ego_pose(scene: structs.SceneLog, frame):
  """(3,) logged ego pose (x, y, yaw) at `frame` of an unbatched scene."""
  return jnp.concatenate([scene.ego_xy[frame], scene.ego_yaw[frame][None]])


def _nearest(distance, k):
  """Indices (k,) of the k smallest entries of distance (n,), n padded up to k."""
  n = distance.shape[-1]
  if n < k:
    distance = jnp.concatenate([distance, jnp.full((k - n,), jnp.inf)])
  _, index = jax.lax.top_k(-distance, k)
  return index


def _take_padded(array, index, axis):
  """Gathers `index` along `axis`, reading zeros where index is beyond the end."""
  n = array.shape[axis]
  safe = jnp.minimum(index, n - 1)
  taken = jnp.take(array, safe, axis=axis)
  inside = (index < n).reshape((-1,) + (1,) * (array.ndim - axis - 1))
  return jnp.where(inside, taken, jnp.zeros_like(taken))


def _masked(values, mask):
  """Zeros `values` (..., *) where `mask` (...) is false."""
  mask = mask.reshape(mask.shape + (1,) * (values.ndim - mask.ndim))
  return jnp.where(mask, values, jnp.zeros_like(values))


def _select_map(
    scene_map: structs.MapPolylines,
    lane_state,
    ego_pose,
    max_lanes,
    max_crosswalks,
) -> structs.MapPolylines:
  """Nearest lane chunks and crosswalks to the ego, in the ego frame."""
  centre = scene_map.lane_centre
  lane_dist = jnp.linalg.norm(centre - ego_pose[:2], axis=-1)
  lane_dist = jnp.where(scene_map.lane_valid, lane_dist, jnp.inf).min(axis=-1)
  lanes = _nearest(lane_dist, max_lanes)
  take = functools.partial(_take_padded, index=lanes, axis=0)
  lane_valid = take(scene_map.lane_valid)
  lane_left = _masked(
      geometry.to_frame(take(scene_map.lane_left), ego_pose), lane_valid
  )
  lane_right = _masked(
      geometry.to_frame(take(scene_map.lane_right), ego_pose), lane_valid
  )
  lane_state = _masked(take(lane_state), lane_valid[:, 0])

  cw_dist = jnp.linalg.norm(scene_map.crosswalk - ego_pose[:2], axis=-1)
  cw_dist = jnp.where(scene_map.crosswalk_valid, cw_dist, jnp.inf).min(axis=-1)
  cws = _nearest(cw_dist, max_crosswalks)
  cw_valid = _take_padded(scene_map.crosswalk_valid, cws, 0)
  crosswalk = _masked(
      geometry.to_frame(_take_padded(scene_map.crosswalk, cws, 0), ego_pose),
      cw_valid,
  )
  return structs.MapPolylines(
      lane_left=lane_left,
      lane_right=lane_right,
      lane_valid=lane_valid,
      lane_state=lane_state.astype(jnp.int32),
      crosswalk=crosswalk,
      crosswalk_valid=cw_valid,
  )


def build_sample(
    scene: structs.SceneLog, frame, ego_pose, shape: SampleShape
) -> structs.Sample:
  """The sample at `frame` of an unbatched scene, seen from `ego_pose`.

  Args:
    scene: unbatched `SceneLog` (F frames, A tracks, L lane chunks).
    frame: () int current frame index (may be traced).
    ego_pose: (3,) pose of the ego frame in the scene frame; the logged pose for
      dataset samples, the simulated pose in closed loop.
    shape: static sample sizes.

  Returns:
    `Sample` with H+1 history frames, T future frames, the N agents nearest to
    the ego (by their latest observed position within the history window) and the
    M lane chunks / C crosswalks nearest to the ego. Entries past the scene's ends
    are masked out (never clamped silently).
  """
  hist, fut = shape.history_frames, shape.future_frames
  num_frames = scene.num_frames
  frame = jnp.asarray(frame, jnp.int32)
  ego_pose = jnp.asarray(ego_pose, jnp.float32)
  last = scene.ego_yaw.shape[0] - 1

  hist_index = frame - jnp.arange(hist + 1)
  hist_valid = (hist_index >= 0) & (hist_index < num_frames)
  hist_index = jnp.clip(hist_index, 0, last)
  fut_index = frame + 1 + jnp.arange(fut)
  fut_valid = fut_index < num_frames
  fut_index = jnp.clip(fut_index, 0, last)

  def ego_xy_yaw(index, valid):
    xy = _masked(geometry.to_frame(scene.ego_xy[index], ego_pose), valid)
    yaw = _masked(
        geometry.wrap_angle(scene.ego_yaw[index] - ego_pose[2]), valid
    )
    return xy, yaw

  ego_history_xy, ego_history_yaw = ego_xy_yaw(hist_index, hist_valid)
  ego_future_xy, ego_future_yaw = ego_xy_yaw(fut_index, fut_valid)

  # Agents: (H+1, A) observations in the history window.
  obs_valid = scene.agent_valid[hist_index] & hist_valid[:, None]
  latest = jnp.argmax(
      obs_valid, axis=0
  )  # (A,) frames-ago of latest observation
  tracks = jnp.arange(obs_valid.shape[1])
  seen = obs_valid.any(axis=0)
  latest_xy = scene.agent_xy[hist_index[latest], tracks]
  distance = jnp.where(
      seen, jnp.linalg.norm(latest_xy - ego_pose[:2], axis=-1), jnp.inf
  )
  agents = _nearest(distance, shape.max_agents)  # (N,)
  in_range = agents < tracks.shape[0]
  agents_safe = jnp.minimum(agents, tracks.shape[0] - 1)
  selected_seen = seen[agents_safe] & in_range

  agent_valid = obs_valid[:, agents_safe].T & selected_seen[:, None]  # (N, H+1)
  agent_xy = scene.agent_xy[hist_index][:, agents_safe].transpose(1, 0, 2)
  agent_xy = _masked(geometry.to_frame(agent_xy, ego_pose), agent_valid)
  agent_yaw = scene.agent_yaw[hist_index][:, agents_safe].T
  agent_yaw = _masked(geometry.wrap_angle(agent_yaw - ego_pose[2]), agent_valid)

  latest_frame = hist_index[latest[agents_safe]]  # (N,)

  def at_latest(field):
    return _masked(field[latest_frame, agents_safe], selected_seen)

  agent_velocity = geometry.rotate(
      at_latest(scene.agent_velocity), -ego_pose[2]
  )
  fut_obs = scene.agent_valid[fut_index][:, agents_safe].T  # (N, T)
  agent_future_valid = fut_obs & fut_valid[None] & selected_seen[:, None]
  agent_future_xy = scene.agent_xy[fut_index][:, agents_safe].transpose(1, 0, 2)
  agent_future_xy = _masked(
      geometry.to_frame(agent_future_xy, ego_pose), agent_future_valid
  )
  agent_future_yaw = _masked(
      geometry.wrap_angle(
          scene.agent_yaw[fut_index][:, agents_safe].T - ego_pose[2]
      ),
      agent_future_valid,
  )

  frame_clamped = jnp.clip(frame, 0, last)
  sample_map = _select_map(
      scene.map,
      scene.lane_state[frame_clamped],
      ego_pose,
      shape.max_lanes,
      shape.max_crosswalks,
  )

  return structs.Sample(
      scene_index=jnp.asarray(scene.scene_index, jnp.int32),
      frame_index=frame,
      ego_pose=ego_pose,
      ego_extent=jnp.array(
          [structs.EGO_LENGTH_M, structs.EGO_WIDTH_M], jnp.float32
      ),
      ego_history_xy=ego_history_xy,
      ego_history_yaw=ego_history_yaw,
      ego_history_valid=hist_valid,
      ego_future_xy=ego_future_xy,
      ego_future_yaw=ego_future_yaw,
      ego_future_valid=fut_valid,
      agent_xy=agent_xy,
      agent_yaw=agent_yaw,
      agent_extent=at_latest(scene.agent_extent),
      agent_velocity=_masked(agent_velocity, selected_seen),
      agent_label=at_latest(scene.agent_label).astype(jnp.int32),
      agent_track_id=jnp.where(
          selected_seen, scene.agent_track_id[agents_safe], -1
      ),
      agent_valid=agent_valid,
      agent_future_xy=agent_future_xy,
      agent_future_yaw=agent_future_yaw,
      agent_future_valid=agent_future_valid,
      map=sample_map,
  )


@functools.partial(jax.jit, static_argnames=("shape",))
def samples_at_frames(scene: structs.SceneLog, frames, shape: SampleShape):
  """Dataset samples (ego frame = logged pose) for frames (K,) -> Sample (K, ...)."""

  def one(frame):
    return build_sample(scene, frame, logged_ego_pose(scene, frame), shape)

  return jax.vmap(one)(frames)
