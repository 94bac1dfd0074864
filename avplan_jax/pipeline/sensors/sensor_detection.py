"""Missed detections: a hard field of view and range, and a detection chance
that falls with distance.

An observation at distance d from the sensor is kept when it lies in the field
of view and range (`degrade.visible`, the study's hard cuts) and a uniform draw
u of that observation is below

  P(d) = detect_max_prob * sigmoid((detect_half_range_m - d) / detect_softness_m)

(P = detect_max_prob at every distance when the half range is inf). The draw is
keyed per (track, scene frame), so each observation is missed independently
and the same way in every sample; a missed frame is a hole the tracker did not
fill. A track with no history observation left becomes padding
(`masking.remove_observations`, applied by the caller).

Occlusion: the synthetic world's lidar already drops objects hidden behind
buildings and vehicles at ingest (synthetic/perception/perception.py); no
occlusion flag reaches a `Sample`, so this model has no occlusion term of its
own.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from avplan_jax.pipeline.sensors import degrade
from avplan_jax.pipeline.sensors import sensor_timeline as timeline
from avplan_jax.pipeline.sensors.sensor_params import SensorParams

STREAM_DETECT = 201


def detection_probability(distance, params: SensorParams):
  """(...) chance that an object at `distance` (...) [m] is detected."""
  logit = (params.detect_half_range_m - distance) / params.detect_softness_m
  return params.detect_max_prob * jax.nn.sigmoid(logit)


def missed(
    tracks: timeline.Tracks,
    view: timeline.SensorView,
    seed,
    scene_index,
    params: SensorParams,
):
  """(..., N, K) bool: valid observations the sensor misses.

  All-false for a full view (360 deg, inf range) and P = 1 everywhere.
  """
  seen = degrade.visible(
      tracks.xy, view.ego_xy, view.ego_yaw, params.max_range_m, params.fov_deg
  )
  key = timeline.track_stream_keys(
      seed, scene_index, tracks.track_id, STREAM_DETECT
  )
  u = timeline.uniform_draws(timeline.observation_keys(key, view.frame), 1)
  distance = timeline.distance_to_sensor(tracks.xy, view)
  fades = (jnp.asarray(params.detect_half_range_m) < jnp.inf) | (
      jnp.asarray(params.detect_max_prob) < 1.0
  )
  dropped = fades & (u[..., 0] >= detection_probability(distance, params))
  return tracks.valid & (~seen | dropped)


def remove(tracks: timeline.Tracks, removed) -> timeline.Tracks:
  """Invalidates and zeroes the `removed` (..., N, K) observations."""
  return tracks.replace(
      xy=jnp.where(removed[..., None], 0.0, tracks.xy),
      yaw=jnp.where(removed, 0.0, tracks.yaw),
      valid=tracks.valid & ~removed,
  )
