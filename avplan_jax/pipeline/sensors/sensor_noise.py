"""Distance-dependent position, heading and size errors of a commodity sensor.

Position. An observation at distance d from the sensor (the ego at that frame)
is moved by e_r along the line of sight and e_t across it, with

  e_r = sigma_r(d) z_r,  sigma_r(d) = range_std_m + range_std_per_m d
                                      + range_std_per_m2 d^2,
  e_t = sigma_t(d) z_t,  sigma_t(d) = lateral_std_m + bearing_std_rad d,
  z = sqrt(c) z_track + sqrt(1 - c) z_observation,

z_track drawn once per track, z_observation per observation (both standard
normal), c = `error_correlation`: z is standard normal, so the error's std at
distance d is exactly sigma(d), and a share c of its variance is a per-track
bias (a monocular detector's depth bias from a wrong size prior persists along
a track; the rest is frame-to-frame jitter). A monocular camera has sigma_r ~
d^2 and a small angular error; radar the reverse.

Heading and size errors: `heading_error`, `size_error`. Draws are keyed per
track and per observation (`sensor_timeline`). Every change is a `jnp.where`
that is all-false at zero std, so zero error is the identity.
"""

from __future__ import annotations

import jax.numpy as jnp

from avplan_jax import geometry
from avplan_jax.pipeline.sensors import sensor_timeline as timeline
from avplan_jax.pipeline.sensors.sensor_params import SensorParams

STREAM_POSITION = 101
STREAM_HEADING = 102
STREAM_SIZE = 103
MIN_SIZE_FACTOR = 0.2


def radial_std(distance, params: SensorParams):
  """(...) line-of-sight position error std [m] at `distance` (...) [m]."""
  return (
      params.range_std_m
      + params.range_std_per_m * distance
      + params.range_std_per_m2 * distance * distance
  )


def tangential_std(distance, params: SensorParams):
  """(...) across-line-of-sight position error std [m] at `distance` [m]."""
  return params.lateral_std_m + params.bearing_std_rad * distance


def heading_std(distance, params: SensorParams):
  """(...) heading error std [rad] at `distance` [m]."""
  return params.heading_std_rad + params.heading_std_rad_per_m * distance


def _mixed_normals(track_key, frame, count, correlation):
  """(..., N, K, count) standard normals, a share `correlation` of the
  variance constant along each track."""
  per_track = timeline.normal_draws(track_key, count)[..., None, :]
  per_obs = timeline.normal_draws(
      timeline.observation_keys(track_key, frame), count
  )
  c = jnp.asarray(correlation, per_obs.dtype)
  return jnp.sqrt(c) * per_track + jnp.sqrt(1.0 - c) * per_obs


def position_error(
    tracks: timeline.Tracks,
    view: timeline.SensorView,
    seed,
    scene_index,
    params: SensorParams,
) -> timeline.Tracks:
  """Moves every valid observation by its distance-dependent error.

  Args:
    tracks: (..., N, K) agent slots; view: the sensor at the K columns.
    seed: () int; scene_index: (...) int (keys with the track ids).
    params: the error coefficients.

  Returns:
    `tracks` with `xy` moved at valid observations (bitwise unchanged when
    both stds are zero).
  """
  key = timeline.track_stream_keys(
      seed, scene_index, tracks.track_id, STREAM_POSITION
  )
  z = _mixed_normals(key, view.frame, 2, params.error_correlation)
  offset = tracks.xy - view.ego_xy[..., None, :, :]
  distance = jnp.sqrt(jnp.sum(offset * offset, axis=-1))
  # Line-of-sight direction; an observation at the sensor uses the ego heading.
  ego_heading = jnp.stack([jnp.cos(view.ego_yaw), jnp.sin(view.ego_yaw)], -1)
  safe = jnp.where(distance > 0, distance, 1.0)[..., None]
  along = jnp.where(
      distance[..., None] > 0, offset / safe, ego_heading[..., None, :, :]
  )
  across = jnp.stack([-along[..., 1], along[..., 0]], axis=-1)
  e_r = radial_std(distance, params) * z[..., 0]
  e_t = tangential_std(distance, params) * z[..., 1]
  moved = tracks.xy + e_r[..., None] * along + e_t[..., None] * across
  on = tracks.valid & (
      (radial_std(distance, params) > 0)
      | (tangential_std(distance, params) > 0)
  )
  return tracks.replace(xy=jnp.where(on[..., None], moved, tracks.xy))


def heading_error(
    tracks: timeline.Tracks,
    view: timeline.SensorView,
    seed,
    scene_index,
    params: SensorParams,
) -> timeline.Tracks:
  """Turns every valid observation by its heading error (shapes as
  `position_error`); bitwise unchanged at zero std.

  Heading: yaw + (heading_std_rad + heading_std_rad_per_m d) z, z mixed as the
  position error's (a share `error_correlation` of its variance per track).
  """
  key = timeline.track_stream_keys(
      seed, scene_index, tracks.track_id, STREAM_HEADING
  )
  z = _mixed_normals(key, view.frame, 1, params.error_correlation)[..., 0]
  std = heading_std(timeline.distance_to_sensor(tracks.xy, view), params)
  on = tracks.valid & (std > 0)
  turned = geometry.wrap_angle(tracks.yaw + std * z)
  return tracks.replace(yaw=jnp.where(on, turned, tracks.yaw))


def size_error(
    tracks: timeline.Tracks, seed, scene_index, params: SensorParams
) -> timeline.Tracks:
  """Scales each track's box by one relative error per track; bitwise
  unchanged at zero std. Padding slots keep their zero extent.

  Size: (length, width) x max(1 + size_std_fraction z_size, 0.2), z_size per
  track (a track keeps one box size; the floor keeps boxes positive).
  """
  key = timeline.track_stream_keys(
      seed, scene_index, tracks.track_id, STREAM_SIZE
  )
  z = timeline.normal_draws(key, 2)
  factor = jnp.maximum(1.0 + params.size_std_fraction * z, MIN_SIZE_FACTOR)
  on = tracks.exists & (jnp.asarray(params.size_std_fraction) > 0)
  return tracks.replace(
      extent=jnp.where(on[..., None], tracks.extent * factor, tracks.extent)
  )
