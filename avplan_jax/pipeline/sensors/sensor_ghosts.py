"""False positives: spurious boxes that live a few frames.

At every scene frame b, each of `GHOSTS_PER_FRAME` candidate ghosts is born
with probability false_positives_per_frame / GHOSTS_PER_FRAME, so on average
false_positives_per_frame ghosts are born per frame, and with a lifetime of L
frames, rate x L are present at any frame (Little's law). A ghost lasts frames
b .. b+L-1 and is fixed relative to the sensor (as reflections and detector
hallucinations are; world-fixed clutter is already in the AV-grade logs): at
distance r = false_positive_range_m sqrt(u) (uniform over the area of the
disc) and a bearing uniform in the field of view, with a random heading, a
car's size (`GHOST_EXTENT_M`), label CAR and zero velocity.

Draws are keyed by (seed, scene, birth frame, candidate), so a ghost is the same
in every sample; a sample's window of K columns sees the ghosts born in the
`MAX_GHOST_LIFETIME_FRAMES - 1` frames before its oldest column up to its last
one. Ghosts seen in the history go into free slots (`sensor_slots`), with ids
from `GHOST_ID_BASE`. Unbatched; the caller vmaps.
"""

from __future__ import annotations

import jax.numpy as jnp

from avplan_jax import geometry
from avplan_jax.data import structs
from avplan_jax.pipeline.sensors import sensor_slots
from avplan_jax.pipeline.sensors import sensor_timeline as timeline
from avplan_jax.pipeline.sensors.sensor_params import GHOSTS_PER_FRAME
from avplan_jax.pipeline.sensors.sensor_params import MAX_GHOST_LIFETIME_FRAMES
from avplan_jax.pipeline.sensors.sensor_params import SensorParams

STREAM_GHOST = 401
GHOST_ID_BASE = 2**29  # below fragment ids, far above real track ids
GHOST_EXTENT_M = (4.5, 1.9)
_GHOST_BIRTHS = 2**16  # birth frames are numbered modulo this in the id


def birth_probability(params: SensorParams):
  """() chance that one ghost candidate is born at a frame (clipped to 1)."""
  return jnp.minimum(params.false_positives_per_frame / GHOSTS_PER_FRAME, 1.0)


def ghost_tracks(
    view: timeline.SensorView, seed, scene_index, params: SensorParams
) -> timeline.Tracks:
  """The ghosts of one sample's window as (G, K) tracks.

  Args:
    view: (K,) the sensor at the sample's columns.
    seed: () int; scene_index: () int.
    params: false-positive rate, range, lifetime and the field of view.

  Returns:
    (G, K) `Tracks`, G = (K + MAX_GHOST_LIFETIME_FRAMES - 1) x GHOSTS_PER_FRAME
    candidates; a candidate that is not born or not in view is all invalid.
  """
  num_columns = view.frame.shape[-1]
  births = (
      view.frame[0]
      - (MAX_GHOST_LIFETIME_FRAMES - 1)
      + jnp.arange(num_columns + MAX_GHOST_LIFETIME_FRAMES - 1)
  )
  birth = jnp.repeat(births, GHOSTS_PER_FRAME)  # (G,)
  slot = jnp.tile(jnp.arange(GHOSTS_PER_FRAME), births.shape[0])
  ghost_number = (
      jnp.remainder(birth, _GHOST_BIRTHS) * GHOSTS_PER_FRAME + slot
  ).astype(jnp.int32)
  key = timeline.track_stream_keys(
      seed, scene_index, ghost_number, STREAM_GHOST
  )
  u = timeline.uniform_draws(key, 4)  # (G, 4): born, distance, bearing, yaw
  born = u[:, 0] < birth_probability(params)
  distance = params.false_positive_range_m * jnp.sqrt(u[:, 1])
  half_fov = jnp.deg2rad(jnp.asarray(params.fov_deg)) / 2
  bearing = (2.0 * u[:, 2] - 1.0) * half_fov
  heading = (2.0 * u[:, 3] - 1.0) * jnp.pi
  lifetime = jnp.asarray(params.false_positive_lifetime_frames).astype(
      jnp.int32
  )
  alive = (view.frame[None, :] >= birth[:, None]) & (
      view.frame[None, :] < birth[:, None] + lifetime
  )
  valid = born[:, None] & alive & view.ego_valid[None, :]
  # Fixed relative to the sensor: rotate by the ego heading at each column.
  local = jnp.stack(
      [distance * jnp.cos(bearing), distance * jnp.sin(bearing)], axis=-1
  )  # (G, 2)
  xy = view.ego_xy[None] + geometry.rotate(
      local[:, None, :], view.ego_yaw[None, :]
  )
  yaw = geometry.wrap_angle(view.ego_yaw[None, :] + heading[:, None])
  exists = valid.any(-1)
  extent = jnp.where(
      exists[:, None], jnp.asarray(GHOST_EXTENT_M, jnp.float32), 0.0
  )
  return timeline.Tracks(
      xy=jnp.where(valid[..., None], xy, 0.0),
      yaw=jnp.where(valid, yaw, 0.0),
      valid=valid,
      extent=extent,
      velocity=jnp.zeros_like(extent),
      label=jnp.where(exists, structs.L5_LABEL_INDEX["CAR"], 0).astype(
          jnp.int32
      ),
      track_id=jnp.where(exists, GHOST_ID_BASE + ghost_number, -1),
  )


def add_ghosts(
    tracks: timeline.Tracks,
    view: timeline.SensorView,
    seed,
    scene_index,
    params: SensorParams,
) -> timeline.Tracks:
  """Adds the window's ghosts to the free slots of (N, K) `tracks`; bitwise
  `tracks` at a zero false-positive rate."""
  ghosts = ghost_tracks(view, seed, scene_index, params)
  return sensor_slots.fill_free_slots(tracks, ghosts, view)
