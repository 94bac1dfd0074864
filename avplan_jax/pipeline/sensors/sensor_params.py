"""The parameters of a commodity-sensor error model (one sensor profile).

A profile is a `SensorParams` NamedTuple of floats: a pytree, so it is passed
traced into the jitted sensor model (`sensor_models.sense_sample`), and profiles
of a mixed fleet stack into one pytree of (P,) leaves (`fleet_mix`). All
defaults are the identity (AV-grade: the logs as they are).

Error shapes (d: distance from the ego to the observation at that frame):

* position, along the line of sight: sigma_r(d) = range_std_m +
  range_std_per_m * d + range_std_per_m2 * d^2 (monocular depth: the d^2 term;
  stereo adds d^2 * disparity_std / (baseline * focal); `from_config` converts
  the config's spelling);
* position, across the line of sight: sigma_t(d) = lateral_std_m +
  bearing_std_rad * d (an angular error; radar's weak axis);
* heading: heading_std_rad + heading_std_rad_per_m * d;
* size: a relative error of std size_std_fraction per track;
* detection: P(d) = detect_max_prob * sigmoid((detect_half_range_m - d) /
  detect_softness_m), after a hard field of view and range;
* false positives, id switches and latency: see their modules.
"""

from __future__ import annotations

import math
from typing import NamedTuple

# Longest false-positive lifetime: ghosts are enumerated over this many birth
# frames before a sample's oldest history frame (a static bound for jit).
MAX_GHOST_LIFETIME_FRAMES = 10
# Ghost candidates born per frame (a static bound: the per-frame birth
# probability is false_positives_per_frame / GHOSTS_PER_FRAME).
GHOSTS_PER_FRAME = 2
# Latency is at most this many frames (the shift must leave a history frame).
MAX_LATENCY_FRAMES = 10


class SensorParams(NamedTuple):
  """One sensor profile's error model (defaults: the identity).

  Attributes:
    fov_deg: hard field of view [deg] centred on the ego heading.
    max_range_m: hard range [m].
    latency_frames: tracks lag the truth by this many 10 Hz frames (integer).
    range_std_m, range_std_per_m, range_std_per_m2: line-of-sight position
      error std coefficients [m, m/m, m/m^2].
    lateral_std_m: across-line-of-sight position error std at d = 0 [m].
    bearing_std_rad: angular error std [rad] (tangential std grows as d times it).
    error_correlation: share of the position and heading error variance that
      is constant along a track (a per-track bias); the rest is drawn per
      observation. In [0, 1].
    heading_std_rad, heading_std_rad_per_m: heading error std [rad, rad/m].
    size_std_fraction: relative (length, width) error std, per track.
    detect_half_range_m: distance [m] at which the detection chance is half
      of `detect_max_prob` (inf: no fall-off).
    detect_softness_m: logistic width of the fall-off [m].
    detect_max_prob: detection chance close to the sensor, in (0, 1].
    fragment_frames: a track's id switches every this many frames (at a
      random per-track phase); 0 = never.
    false_positives_per_frame: expected spurious tracks born per frame.
    false_positive_range_m: spurious tracks appear within this distance [m].
    false_positive_lifetime_frames: frames a spurious track lasts (integer).
  """

  fov_deg: float = 360.0
  max_range_m: float = math.inf
  latency_frames: float = 0.0
  range_std_m: float = 0.0
  range_std_per_m: float = 0.0
  range_std_per_m2: float = 0.0
  lateral_std_m: float = 0.0
  bearing_std_rad: float = 0.0
  error_correlation: float = 0.5
  heading_std_rad: float = 0.0
  heading_std_rad_per_m: float = 0.0
  size_std_fraction: float = 0.0
  detect_half_range_m: float = math.inf
  detect_softness_m: float = 10.0
  detect_max_prob: float = 1.0
  fragment_frames: float = 0.0
  false_positives_per_frame: float = 0.0
  false_positive_range_m: float = 50.0
  false_positive_lifetime_frames: float = 3.0

  @classmethod
  def from_config(
      cls, profile, where: str = "sensor profile"
  ) -> "SensorParams":
    """Params of one profile ConfigDict (configs/base.py `_sensor_profile`).

    The stereo term d^2 * disparity_std_px / (baseline_m * focal_px) (the
    depth error of a disparity error, Z = b f / disparity) is added to
    `range_std_per_m2` when `stereo_baseline_m` > 0.

    The config spelling (`config.degrade.fleet.profile_k`, configs/base.py) uses
    degrees for angles and stereo camera constants; `from_config` converts.

    Raises:
      ValueError: a field out of range, named with `where`.
    """
    quadratic = float(profile.range_std_per_m2)
    if profile.stereo_baseline_m > 0:
      if profile.stereo_focal_px <= 0:
        raise ValueError(
            f"{where}.stereo_focal_px must be > 0 with a stereo "
            f"baseline, got {profile.stereo_focal_px!r}"
        )
      quadratic += float(profile.stereo_disparity_std_px) / (
          float(profile.stereo_baseline_m) * float(profile.stereo_focal_px)
      )
    params = cls(
        fov_deg=float(profile.fov_deg),
        max_range_m=float(profile.max_range_m),
        latency_frames=float(profile.latency_frames),
        range_std_m=float(profile.range_std_m),
        range_std_per_m=float(profile.range_std_per_m),
        range_std_per_m2=quadratic,
        lateral_std_m=float(profile.lateral_std_m),
        bearing_std_rad=math.radians(profile.bearing_std_deg),
        error_correlation=float(profile.error_correlation),
        heading_std_rad=math.radians(profile.heading_std_deg),
        heading_std_rad_per_m=math.radians(profile.heading_std_deg_per_m),
        size_std_fraction=float(profile.size_std_fraction),
        detect_half_range_m=float(profile.detect_half_range_m),
        detect_softness_m=float(profile.detect_softness_m),
        detect_max_prob=float(profile.detect_max_prob),
        fragment_frames=float(profile.fragment_frames),
        false_positives_per_frame=float(profile.false_positives_per_frame),
        false_positive_range_m=float(profile.false_positive_range_m),
        false_positive_lifetime_frames=float(
            profile.false_positive_lifetime_frames
        ),
    )
    return params.validated(where)

  def validated(self, where: str = "SensorParams") -> "SensorParams":
    """Returns self, or raises ValueError naming the first bad field."""
    for name, value in self._asdict().items():
      is_valid, expected = _VALID[name]
      if not is_valid(value):
        raise ValueError(f"{where}.{name} must be {expected}, got {value!r}")
    return self

  @property
  def is_identity(self) -> bool:
    """Whether the profile changes nothing (concrete values only)."""
    return self == IDENTITY


def _non_negative(v):
  return 0 <= v < math.inf


def _whole(low, high):
  return lambda v: low <= v <= high and float(v).is_integer()


_VALID = {
    "fov_deg": (lambda v: 0 < v <= 360, "in (0, 360]"),
    "max_range_m": (lambda v: v > 0, "> 0 (inf = unlimited)"),
    "latency_frames": (
        _whole(0, MAX_LATENCY_FRAMES),
        f"a whole number in [0, {MAX_LATENCY_FRAMES}]",
    ),
    "range_std_m": (_non_negative, "finite and >= 0"),
    "range_std_per_m": (_non_negative, "finite and >= 0"),
    "range_std_per_m2": (_non_negative, "finite and >= 0"),
    "lateral_std_m": (_non_negative, "finite and >= 0"),
    "bearing_std_rad": (_non_negative, "finite and >= 0"),
    "error_correlation": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "heading_std_rad": (_non_negative, "finite and >= 0"),
    "heading_std_rad_per_m": (_non_negative, "finite and >= 0"),
    "size_std_fraction": (lambda v: 0 <= v < 1, "in [0, 1)"),
    "detect_half_range_m": (lambda v: v > 0, "> 0 (inf = no fall-off)"),
    "detect_softness_m": (lambda v: 0 < v < math.inf, "finite and > 0"),
    "detect_max_prob": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "fragment_frames": (
        lambda v: v == 0 or (v >= 1 and float(v).is_integer() and v < math.inf),
        "0 (never) or a whole number >= 1",
    ),
    "false_positives_per_frame": (
        lambda v: 0 <= v <= GHOSTS_PER_FRAME,
        f"in [0, {GHOSTS_PER_FRAME}]",
    ),
    "false_positive_range_m": (lambda v: 0 < v < math.inf, "finite and > 0"),
    "false_positive_lifetime_frames": (
        _whole(1, MAX_GHOST_LIFETIME_FRAMES),
        f"a whole number in [1, {MAX_GHOST_LIFETIME_FRAMES}]",
    ),
}

IDENTITY = SensorParams()
