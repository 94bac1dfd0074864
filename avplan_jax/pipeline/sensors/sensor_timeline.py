"""A sample's agent slots on one time axis, and the keys of their observations.

The sensor models act on a track's history and future alike (latency moves
observations across the current frame), so they see the agent slots of a
`Sample` as `Tracks`: K = H+1+T columns in time order, oldest history frame
first, column H the current frame, columns H+1.. the future. `SensorView` holds
the ego (the sensor) at those columns and their scene frame numbers.

Keys. An observation's random draws come from the track key of
`degrade.track_keys` (seed, scene, track id) folded with a stream (one per error
model, so the models draw independently) and the observation's *scene frame*
(frame_index - k for history index k, frame_index + 1 + t for future step t):
the observation of a track at a scene frame gets the same draws in every sample
that holds it, whatever its column or slot.

Converting to `Tracks` and back only reorders leaves, so an unchanged `Tracks`
gives back the sample bitwise.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from avplan_jax.data import structs
from avplan_jax.pipeline.sensors import degrade


@flax.struct.dataclass
class Tracks:
  """Agent slots of one sample on one time axis (K = H+1+T columns).

  Attributes:
    xy: (..., N, K, 2) centroids, sample ego frame [m].
    yaw: (..., N, K) headings [rad].
    valid: (..., N, K) bool observed at that column.
    extent: (..., N, 2) (length, width) [m].
    velocity: (..., N, 2) velocity at the latest observation [m/s].
    label: (..., N) int32 L5 label index.
    track_id: (..., N) int32 (-1 padding).
  """

  xy: np.ndarray
  yaw: np.ndarray
  valid: np.ndarray
  extent: np.ndarray
  velocity: np.ndarray
  label: np.ndarray
  track_id: np.ndarray

  @property
  def exists(self):
    """(..., N) bool: observed at some column."""
    return self.valid.any(axis=-1)


@flax.struct.dataclass
class SensorView:
  """The sensor (the ego) at each column of a `Tracks`.

  Attributes:
    ego_xy: (..., K, 2) ego centre [m]; ego_yaw: (..., K) [rad].
    frame: (..., K) int32 scene frame of the column.
    ego_valid: (..., K) bool the ego (the frame) exists at the column.
    history: (..., K) bool the column is a history frame (not the future).
  """

  ego_xy: np.ndarray
  ego_yaw: np.ndarray
  ego_valid: np.ndarray
  frame: np.ndarray
  history: np.ndarray


def _history_first(x, axis):
  """History arrays are "frames ago"; time order reverses them."""
  return jnp.flip(x, axis=axis)


def to_tracks(sample: structs.Sample) -> tuple[Tracks, SensorView]:
  """The sample's agent slots and sensor on one time axis (any batch dims)."""
  num_history = sample.agent_yaw.shape[-1]
  num_future = sample.agent_future_yaw.shape[-1]
  tracks = Tracks(
      xy=jnp.concatenate(
          [_history_first(sample.agent_xy, -2), sample.agent_future_xy], axis=-2
      ),
      yaw=jnp.concatenate(
          [_history_first(sample.agent_yaw, -1), sample.agent_future_yaw],
          axis=-1,
      ),
      valid=jnp.concatenate(
          [_history_first(sample.agent_valid, -1), sample.agent_future_valid],
          axis=-1,
      ),
      extent=sample.agent_extent,
      velocity=sample.agent_velocity,
      label=sample.agent_label,
      track_id=sample.agent_track_id,
  )
  offsets = jnp.arange(-(num_history - 1), num_future + 1, dtype=jnp.int32)
  frame = jnp.asarray(sample.frame_index, jnp.int32)[..., None] + offsets
  history = jnp.arange(num_history + num_future) < num_history
  view = SensorView(
      ego_xy=jnp.concatenate(
          [_history_first(sample.ego_history_xy, -2), sample.ego_future_xy],
          axis=-2,
      ),
      ego_yaw=jnp.concatenate(
          [_history_first(sample.ego_history_yaw, -1), sample.ego_future_yaw],
          axis=-1,
      ),
      ego_valid=jnp.concatenate(
          [
              _history_first(sample.ego_history_valid, -1),
              sample.ego_future_valid,
          ],
          axis=-1,
      ),
      frame=frame,
      history=jnp.broadcast_to(history, frame.shape),
  )
  return tracks, view


def with_tracks(sample: structs.Sample, tracks: Tracks) -> structs.Sample:
  """The sample with its agent slots replaced by `tracks` (inverse of
  `to_tracks`; values under a false mask must already be zero)."""
  h = sample.agent_yaw.shape[-1]
  return sample.replace(
      agent_xy=_history_first(tracks.xy[..., :h, :], -2),
      agent_yaw=_history_first(tracks.yaw[..., :h], -1),
      agent_valid=_history_first(tracks.valid[..., :h], -1),
      agent_future_xy=tracks.xy[..., h:, :],
      agent_future_yaw=tracks.yaw[..., h:],
      agent_future_valid=tracks.valid[..., h:],
      agent_extent=tracks.extent,
      agent_velocity=tracks.velocity,
      agent_label=tracks.label,
      agent_track_id=tracks.track_id,
  )


def track_stream_keys(seed, scene_index, track_id, stream: int):
  """(..., N) keys of (seed, scene, track) for one error model's `stream`."""
  keys = degrade.track_keys(seed, scene_index, track_id)
  return _fold_all(keys, jnp.full(keys.shape, stream, jnp.int32))


def observation_keys(track_key, frame):
  """(..., N, K) keys of each track's observation at each scene frame.

  Args:
    track_key: (..., N) keys (`track_stream_keys`).
    frame: (..., K) int32 scene frames (`SensorView.frame`).
  """
  keys = jnp.broadcast_to(
      track_key[..., None], track_key.shape + frame.shape[-1:]
  )
  frames = jnp.broadcast_to(frame[..., None, :], keys.shape)
  return _fold_all(keys, frames)


def _fold_all(keys, data):
  """fold_in of each key (...) with its int32 `data` (...)."""
  flat = jax.vmap(jax.random.fold_in)(keys.reshape(-1), data.reshape(-1))
  return flat.reshape(keys.shape)


def normal_draws(keys, count: int):
  """(..., count) standard normal draws per key (...)."""
  flat = jax.vmap(lambda k: jax.random.normal(k, (count,)))(keys.reshape(-1))
  return flat.reshape(keys.shape + (count,))


def uniform_draws(keys, count: int):
  """(..., count) uniform [0, 1) draws per key (...)."""
  flat = jax.vmap(lambda k: jax.random.uniform(k, (count,)))(keys.reshape(-1))
  return flat.reshape(keys.shape + (count,))


def distance_to_sensor(xy, view: SensorView):
  """(..., N, K) distance [m] of positions (..., N, K, 2) from the ego."""
  offset = xy - view.ego_xy[..., None, :, :]
  return jnp.sqrt(jnp.sum(offset * offset, axis=-1))
