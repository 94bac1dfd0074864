"""Simulated cheaper perception: range, field of view, positional and yaw noise.

Applied to training samples only (evaluation always sees AV-grade input). The four
knobs follow the study (Sec. "Altering quality"):

* range R and field of view F remove what a sensor could not see (`visible`);
* positional noise by IoU u and rotational noise r shift whole tracks, with
  draws per track (`track_noise`, `lateral_offset_for_iou`, `track_keys`).

Range and field of view are decided on the true positions (what the sensor could
see); noise is added afterwards to the observations that remain.

AV-grade parameters (R = inf, F = 360, u = 1, r = 0) return the sample bitwise
unchanged: every change is a `jnp.where` whose condition is all-false there.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from avplan_jax import geometry
from avplan_jax.data import structs
from avplan_jax.pipeline.sensors import masking


class DegradeParams(NamedTuple):
  """Perception degradation knobs (defaults: AV-grade, the identity).

  A NamedTuple of floats: a pytree, so it is passed traced (and can be vmapped
  over a sweep), and hashable, so it can also be a static argument of a caller's
  jit.

  Attributes:
    range_m: R [m]; observations farther than this are removed.
    fov_deg: F [deg]; field of view centred on the ego heading.
    iou: u in (0, 1]; target IoU of the shifted box with the true box.
    rotation_noise_rad: r [rad]; yaw offset per track is r * N(0, 1).
  """

  range_m: float = math.inf
  fov_deg: float = 360.0
  iou: float = 1.0
  rotation_noise_rad: float = 0.0

  @classmethod
  def from_config(cls, degrade_config) -> "DegradeParams":
    """Builds params from `config.degrade`; ValueError names a bad field."""
    fields = dict(
        range_m=float(degrade_config.range_m),
        fov_deg=float(degrade_config.fov_deg),
        iou=float(degrade_config.iou),
        rotation_noise_deg=float(degrade_config.rotation_noise_deg),
    )
    _check_ranges(fields, "config.degrade.")
    return cls(
        range_m=fields["range_m"],
        fov_deg=fields["fov_deg"],
        iou=fields["iou"],
        rotation_noise_rad=math.radians(fields["rotation_noise_deg"]),
    )

  def validated(self) -> "DegradeParams":
    """Returns self, or raises ValueError naming the first out-of-range field.

    Only for concrete (Python) values; traced params cannot be checked.
    """
    _check_ranges(self._asdict(), "DegradeParams.")
    return self


# Allowed values per field name (config and params spellings); NaN fails them all.
_VALID_RANGES = {
    "range_m": (lambda v: v > 0, "> 0 (inf = unlimited)"),
    "fov_deg": (lambda v: 0 < v <= 360, "in (0, 360]"),
    "iou": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "rotation_noise_deg": (lambda v: 0 <= v < math.inf, "finite and >= 0"),
    "rotation_noise_rad": (lambda v: 0 <= v < math.inf, "finite and >= 0"),
}


def _check_ranges(fields, prefix):
  """Raises ValueError for the first field (name -> value) outside its range."""
  for name, value in fields.items():
    is_valid, expected = _VALID_RANGES[name]
    if not is_valid(value):
      raise ValueError(f"{prefix}{name} must be {expected}, got {value!r}")


def visible(points, ego_xy, ego_yaw, range_m, fov_deg):
  """Whether a sensor with range R and field of view F sees each point.

  * Range R: an agent observation is removed when its distance to the ego at
    that frame is strictly greater than R (distance == R is kept). History frame
    k compares `agent_xy[:, k]` with `ego_history_xy[k]`, future step t compares
    `agent_future_xy[:, t]` with `ego_future_xy[t]`.

  * Field of view F: an observation is removed when its bearing from the ego,
    relative to the ego heading at that frame, lies outside [-F/2, F/2] (the
    boundary is kept); F >= 360 keeps everything.

  Args:
    points: (..., N, K, 2) agent positions over K frames, ego frame of the sample.
    ego_xy: (..., K, 2) ego position at those frames, same frame.
    ego_yaw: (..., K) ego heading at those frames, same frame.
    range_m: R [m]; a point at distance > R is not seen.
    fov_deg: F [deg]; a point whose bearing from the ego heading is outside
      [-F/2, F/2] is not seen; F >= 360 sees all around.

  Returns:
    (..., N, K) bool.
  """
  offset = points - ego_xy[..., None, :, :]
  distance = jnp.sqrt(jnp.sum(offset * offset, axis=-1))
  # Rotating into the ego heading and taking atan2 (rather than subtracting yaws
  # and wrapping) keeps a bearing of exactly F/2 exact when the heading is 0.
  ahead = geometry.rotate(offset, -ego_yaw[..., None, :])
  bearing = jnp.abs(jnp.arctan2(ahead[..., 1], ahead[..., 0]))
  half_fov = jnp.deg2rad(jnp.asarray(fov_deg, offset.dtype) / 2)
  in_fov = (bearing <= half_fov) | (jnp.asarray(fov_deg) >= 360.0)
  return (distance <= range_m) & in_fov


def track_keys(seed, scene_index, track_id):
  """Per-track PRNG keys folded from (seed, scene_index, track_id).

  The random draws of a track come from a key folded from (seed, scene_index,
  track_id), never from the sample, so a track gets the same draws in every
  sample it appears in, whatever slot it sits in. The metric offset scales with
  the box extent stored in the sample (constant along a track in practice).

  Args:
    seed: () int (may be traced).
    scene_index: (...) int scene of each sample.
    track_id: (..., N) int track ids.

  Returns:
    (..., N) typed key array; equal for equal (seed, scene, track) triples.
  """
  scene_index = jnp.broadcast_to(
      jnp.asarray(scene_index)[..., None], jnp.shape(track_id)
  )
  root = jax.random.key(seed)

  def fold(scene, track):
    return jax.random.fold_in(jax.random.fold_in(root, scene), track)

  flat = jax.vmap(fold)(scene_index.reshape(-1), jnp.reshape(track_id, -1))
  return flat.reshape(jnp.shape(track_id))


def _draw_for_tracks(keys):
  """Unit random draws per track key (...,): (uniform[-1,1], sign, normal)."""

  def draw(key):
    along, side, turn = jax.random.split(key, 3)
    return (
        jax.random.uniform(along, minval=-1.0, maxval=1.0),
        jnp.where(jax.random.bernoulli(side), 1.0, -1.0),
        jax.random.normal(turn),
    )

  flat = jax.vmap(draw)(keys.reshape(-1))
  return tuple(x.reshape(keys.shape) for x in flat)


def max_longitudinal_offset(length, iou):
  """(...) largest |dx| [m] for which a same-size box can still reach IoU `iou`."""
  return length * (1.0 - iou) / (1.0 + iou)


def lateral_offset_for_iou(longitudinal, length, width, iou):
  """|dy| [m] giving IoU `iou` for a same-size box shifted by (dx, dy).

  Positional noise by IoU u: one offset per track, in the agent's own frame.
  The longitudinal offset is uniform in [-dx_max, dx_max] with
  dx_max = l (1 - u) / (1 + u), the largest shift that can still reach IoU u
  (with no lateral shift); the lateral offset |dy| is then solved in closed form
  so the shifted box (same size and yaw) has IoU exactly u with the true box,
  with a random sign. For same-size boxes aligned in their own frame, the
  intersection is I = (l - |dx|)(w - |dy|) and IoU = I / (2 l w - I), so
  I = 2 l w u / (1 + u) and |dy| = w - I / (l - |dx|). The offset is rotated by
  the agent's true heading at each frame and added to every position of the
  track (history and future).

  Args:
    longitudinal: (...) dx [m], |dx| <= `max_longitudinal_offset(length, iou)`.
    length: (...) box length l [m].
    width: (...) box width w [m].
    iou: () or (...) target IoU u in (0, 1].

  Returns:
    (...) non-negative |dy| [m]; 0 for degenerate boxes (l or w = 0).
  """
  intersection = 2.0 * length * width * iou / (1.0 + iou)
  overlap_length = length - jnp.abs(longitudinal)
  proper = (length > 0) & (width > 0)
  safe_length = jnp.where(proper, overlap_length, 1.0)
  lateral = jnp.where(proper, width - intersection / safe_length, 0.0)
  return jnp.maximum(lateral, 0.0)  # rounding at |dx| = dx_max


def track_noise(keys, extent, params: DegradeParams):
  """Per-track positional offset (agent frame) and yaw offset.

  Rotational noise r: one offset r * N(0, 1) per track added to every heading
  of the track (velocities are left alone: trackers estimate them from
  positions).

  Args:
    keys: (..., N) per-track keys from `track_keys`.
    extent: (..., N, 2) box (length, width) [m].
    params: the noise levels (`iou`, `rotation_noise_rad`).

  Returns:
    offset: (..., N, 2) (longitudinal, lateral) shift in the agent frame [m].
    yaw_offset: (..., N) [rad].
  """
  unit_along, side, unit_turn = _draw_for_tracks(keys)
  length, width = extent[..., 0], extent[..., 1]
  longitudinal = unit_along * max_longitudinal_offset(length, params.iou)
  lateral = side * lateral_offset_for_iou(
      longitudinal, length, width, params.iou
  )
  offset = jnp.stack([longitudinal, lateral], axis=-1)
  return offset, unit_turn * params.rotation_noise_rad


def _shift_track(xy, yaw, valid, offset, yaw_offset, params: DegradeParams):
  """Applies one track offset to a track's frames.

  Args:
    xy: (..., N, K, 2) positions; yaw: (..., N, K) true headings; valid: (..., N, K).
    offset: (..., N, 2) agent-frame shift; yaw_offset: (..., N).
    params: tells whether each kind of noise is on (structural identity when off).

  Returns:
    (xy, yaw) with the noise added at valid frames only.
  """
  shift = geometry.rotate(offset[..., None, :], yaw)
  shift_on = valid & (jnp.asarray(params.iou) < 1.0)
  turn_on = valid & (jnp.asarray(params.rotation_noise_rad) > 0.0)
  noisy_xy = jnp.where(shift_on[..., None], xy + shift, xy)
  noisy_yaw = jnp.where(
      turn_on, geometry.wrap_angle(yaw + yaw_offset[..., None]), yaw
  )
  return noisy_xy, noisy_yaw


@jax.jit
def degrade_sample(
    sample: structs.Sample, params: DegradeParams, seed
) -> structs.Sample:
  """Simulates a cheaper perception on a (batch of) training sample(s).

  Jitted with the params as traced pytree leaves: one compilation serves every
  degradation level (a sweep never recompiles), and eager calls stay fast.

  Args:
    sample: `Sample` with any leading batch dimensions.
    params: degradation knobs.
    seed: () int keying the per-track noise with (scene_index, track_id).

  Returns:
    The degraded `Sample`: observations outside range / field of view removed
    (`masking.remove_observations`), the remaining ones shifted and turned by their
    track's noise. Ego, map and all other fields are untouched; AV-grade params
    return the input bitwise.
  """
  hist_seen = visible(
      sample.agent_xy,
      sample.ego_history_xy,
      sample.ego_history_yaw,
      params.range_m,
      params.fov_deg,
  )
  fut_seen = visible(
      sample.agent_future_xy,
      sample.ego_future_xy,
      sample.ego_future_yaw,
      params.range_m,
      params.fov_deg,
  )
  kept = masking.remove_observations(sample, ~hist_seen, ~fut_seen)

  keys = track_keys(seed, kept.scene_index, kept.agent_track_id)
  offset, yaw_offset = track_noise(keys, kept.agent_extent, params)
  agent_xy, agent_yaw = _shift_track(
      kept.agent_xy,
      kept.agent_yaw,
      kept.agent_valid,
      offset,
      yaw_offset,
      params,
  )
  future_xy, future_yaw = _shift_track(
      kept.agent_future_xy,
      kept.agent_future_yaw,
      kept.agent_future_valid,
      offset,
      yaw_offset,
      params,
  )
  return kept.replace(
      agent_xy=agent_xy,
      agent_yaw=agent_yaw,
      agent_future_xy=future_xy,
      agent_future_yaw=future_yaw,
  )
