"""Tracker faults: latency (tracks lag the truth) and fragmentation (id switches).

Latency n frames: what the track reports at a frame is the truth n frames
earlier, at every history and future column: column i of the output holds
column i - n of the input (time order, `sensor_timeline`), and the first n
columns, whose truth lies before the window, are unobserved. The ego is not
delayed (its pose comes from its own localisation). Extent, velocity and label
are left as they are (constant along a track in practice).

Fragmentation every E frames: a track's id switches at scene frames f with
(f + phase) % E == 0, phase drawn per track in [0, E), so its fragments have
the id `fragment_id(track, epoch)` with epoch = (f + phase) // E: the same
fragment, id and per-track noise draws in every sample. In a sample the slot
keeps the fragment of its latest history observation; the history before that
fragment moves to a free slot under the previous fragment's id (with E < H+1
several older fragments would share that slot: E >= H+1 is exact), and future
observations of later fragments are dropped (no model reads agent futures; the
id they would have is a new track's). Switches redraw the per-track noise.
"""

from __future__ import annotations

import jax.numpy as jnp

from avplan_jax.pipeline.sensors import sensor_slots
from avplan_jax.pipeline.sensors import sensor_timeline as timeline
from avplan_jax.pipeline.sensors.sensor_params import SensorParams

STREAM_FRAGMENT = 301
# Fragment ids live in [FRAGMENT_ID_BASE, 2^31): far above real track ids,
# 1024 epochs per track (20 bits of the track id kept).
FRAGMENT_ID_BASE = 2**30
_EPOCHS = 1024
_TRACK_BITS = 2**20


def lag(tracks: timeline.Tracks, params: SensorParams) -> timeline.Tracks:
  """Delays every track by `params.latency_frames` columns (any batch dims).

  Returns bitwise `tracks` at latency 0. Slots left without a history
  observation are the caller's to clear (`sensor_slots.clear_unseen`).
  """
  num_columns = tracks.valid.shape[-1]
  delay = jnp.asarray(params.latency_frames).astype(jnp.int32)
  source = jnp.arange(num_columns) - delay
  observed = source >= 0
  source = jnp.clip(source, 0, num_columns - 1)
  valid = jnp.take(tracks.valid, source, axis=-1) & observed
  xy = jnp.where(valid[..., None], jnp.take(tracks.xy, source, axis=-2), 0.0)
  yaw = jnp.where(valid, jnp.take(tracks.yaw, source, axis=-1), 0.0)
  on = delay > 0
  return tracks.replace(
      xy=jnp.where(on, xy, tracks.xy),
      yaw=jnp.where(on, yaw, tracks.yaw),
      valid=jnp.where(on, valid, tracks.valid),
  )


def fragment_id(track_id, epoch):
  """(...) int32 id of a track's fragment (track ids (...), epochs (...))."""
  return (
      FRAGMENT_ID_BASE
      + jnp.remainder(track_id, _TRACK_BITS) * _EPOCHS
      + jnp.remainder(epoch, _EPOCHS)
  ).astype(jnp.int32)


def epochs(
    tracks: timeline.Tracks,
    view: timeline.SensorView,
    seed,
    scene_index,
    params: SensorParams,
):
  """(..., N, K) int32 fragment epoch of each track at each column."""
  period = jnp.maximum(jnp.asarray(params.fragment_frames).astype(jnp.int32), 1)
  key = timeline.track_stream_keys(
      seed, scene_index, tracks.track_id, STREAM_FRAGMENT
  )
  phase = jnp.floor(timeline.uniform_draws(key, 1)[..., 0] * period).astype(
      jnp.int32
  )
  return jnp.floor_divide(view.frame[..., None, :] + phase[..., None], period)


def fragment(
    tracks: timeline.Tracks,
    view: timeline.SensorView,
    seed,
    scene_index,
    params: SensorParams,
) -> timeline.Tracks:
  """Splits unbatched slots (N, K) at their id switches (module docstring).

  Bitwise `tracks` when `fragment_frames` is 0.
  """
  epoch = epochs(tracks, view, seed, scene_index, params)
  history_valid = tracks.valid & view.history
  # Latest valid history column of each slot (its fragment stays in the slot).
  num_columns = tracks.valid.shape[-1]
  latest = jnp.max(jnp.where(history_valid, jnp.arange(num_columns), -1), -1)
  current = jnp.take_along_axis(epoch, jnp.maximum(latest, 0)[:, None], -1)[
      :, 0
  ]
  on = (jnp.asarray(params.fragment_frames) > 0) & (tracks.track_id != -1)
  older = on[:, None] & tracks.valid & (epoch < current[:, None])
  later = on[:, None] & tracks.valid & (epoch > current[:, None])
  moved = older & view.history
  keep = tracks.valid & ~older & ~later

  def part(mask):
    return tracks.replace(
        xy=jnp.where(mask[..., None], tracks.xy, 0.0),
        yaw=jnp.where(mask, tracks.yaw, 0.0),
        valid=mask,
    )

  split = on[:, None] & (older | later)
  kept = part(keep)
  kept = kept.replace(
      xy=jnp.where(split[..., None], kept.xy, tracks.xy),
      yaw=jnp.where(split, kept.yaw, tracks.yaw),
      valid=jnp.where(split, kept.valid, tracks.valid),
      track_id=jnp.where(
          on, fragment_id(tracks.track_id, current), tracks.track_id
      ),
  )
  previous = part(moved).replace(
      track_id=fragment_id(tracks.track_id, current - 1)
  )
  previous = previous.replace(
      track_id=jnp.where(moved.any(-1), previous.track_id, -1)
  )
  return sensor_slots.fill_free_slots(kept, previous, view)
