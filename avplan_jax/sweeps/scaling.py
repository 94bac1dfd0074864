"""Saturating power laws of error against data, and equivalent-hours multipliers.

The second edition asks how much lower-quality data is worth: per setting the
validation error against training hours is fitted by error = a h^-b + c (`fit`;
c is the error no amount of that data removes), and a degraded setting is
compared with AV-grade by the equivalent-hours multiplier (`multiplier`): how
many times H hours of degraded data match the AV-grade error at H hours.
Intervals are percentile bootstraps (`bootstrap_fits`, `multiplier_interval`)
over validation scenes (shared by every model, so resampled once per draw) and
seeds (independent trainings, resampled per size and setting).

Inputs are per-scene values of shape (K sizes, N seeds, S scenes) with
optional per-scene weights (e.g. samples per scene); S = 1 gives a bootstrap
over seeds alone.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple, Sequence

import numpy as np
from scipy import optimize

from avplan_jax.sweeps import intervals

DRAWS = 1000
MAX_EXPONENT = 5.0  # b beyond this is a step, not a power law


class Fit(NamedTuple):
  """error(h) = a h^-b + c, a > 0, b > 0, c >= 0."""

  a: float
  b: float
  c: float

  def __call__(self, hours):
    return self.a * np.asarray(hours, np.float64) ** -self.b + self.c


NO_FIT = Fit(math.nan, math.nan, math.nan)


def power_law(hours, a, b, c):
  """a hours^-b + c, elementwise."""
  return a * np.power(hours, -b) + c


def fit(hours, errors) -> Fit:
  """Least-squares a h^-b + c through (hours (K,), errors (K,)).

  Bounds a, b in (0, inf) x (0, `MAX_EXPONENT`], c in [0, min(errors)] (the
  asymptote cannot lie above every measured error when the curve falls).
  Start: b = 0.5, c = half the smallest error, a through the first point.
  NO_FIT with fewer than 3 finite points or when the optimiser fails.
  """
  hours = np.asarray(hours, np.float64)
  errors = np.asarray(errors, np.float64)
  keep = np.isfinite(hours) & np.isfinite(errors) & (hours > 0)
  hours, errors = hours[keep], errors[keep]
  if hours.size < 3:
    return NO_FIT
  floor = float(errors.min())
  c0 = 0.5 * floor
  first = int(np.argmin(hours))
  a0 = max(float(errors[first]) - c0, 1e-6) * hours[first] ** 0.5
  tiny = 1e-12
  try:
    # The covariance is not used: a flat curve's missing one is no failure.
    with warnings.catch_warnings():
      warnings.simplefilter("ignore", optimize.OptimizeWarning)
      params, _ = optimize.curve_fit(
          power_law,
          hours,
          errors,
          p0=(a0, 0.5, c0),
          bounds=(
              (tiny, tiny, 0.0),
              (np.inf, MAX_EXPONENT, max(floor, tiny)),
          ),
          maxfev=20000,
      )
  except (RuntimeError, ValueError):
    return NO_FIT
  return Fit(*(float(p) for p in params))


def _check_values(hours, values):
  values = np.asarray(values, np.float64)
  if values.ndim != 3 or values.shape[0] != len(hours):
    raise ValueError(
        f"values must be (K sizes, N seeds, S scenes) with K = {len(hours)}, "
        f"got {values.shape}"
    )
  return values


def size_errors(values, weights=None) -> np.ndarray:
  """(K,) error per size: the weighted scene mean of each seed, then the mean
  over seeds. values (K, N, S); weights broadcastable to it (None: equal)."""
  values = np.asarray(values, np.float64)
  w = (
      np.ones_like(values)
      if weights is None
      else np.broadcast_to(np.asarray(weights, np.float64), values.shape)
  )
  per_seed = (values * w).sum(-1) / w.sum(-1)  # (K, N)
  return np.nanmean(per_seed, axis=1)


def _draw(values, weights, scene_weights, rng):
  """One bootstrap draw's (K,) errors: seeds resampled per size, scenes
  reweighted by the draw's shared `scene_weights` (S,)."""
  k, n, _ = values.shape
  seeds = rng.integers(0, n, size=(k, n))
  picked = np.take_along_axis(values, seeds[:, :, None], axis=1)
  w = np.broadcast_to(
      np.ones(()) if weights is None else np.asarray(weights, np.float64),
      values.shape,
  )
  w = np.take_along_axis(w, seeds[:, :, None], axis=1) * scene_weights
  return size_errors(picked, w)


def _scene_weights(scenes: int, draws: int, rng) -> np.ndarray:
  """(draws, S) multinomial counts: scenes drawn with replacement."""
  return rng.multinomial(scenes, np.full(scenes, 1.0 / scenes), size=draws)


def bootstrap_size_errors(
    values, rng: np.random.Generator, weights=None, draws: int = DRAWS
) -> np.ndarray:
  """(draws, K) bootstrap size errors of one setting: per draw, scenes drawn
  with replacement (the same for every size) and seeds per size.

  Args:
    values: (K, N, S) per-scene errors of each size and seed, on the same S
      validation scenes.
    rng: seeded generator (a report is the same every time it is written).
    weights: per-scene weights broadcastable to values (None: equal).
    draws: bootstrap draws.
  """
  values = np.asarray(values, np.float64)
  scene_weights = _scene_weights(values.shape[2], draws, rng)
  return np.array([_draw(values, weights, sw, rng) for sw in scene_weights])


def bootstrap_fits(
    hours, values, rng: np.random.Generator, weights=None, draws: int = DRAWS
) -> np.ndarray:
  """(draws, 3) bootstrap (a, b, c) of one setting; NaN rows where a fit failed.

  hours: (K,) training hours; the other arguments as in
  `bootstrap_size_errors`, each draw's size errors fitted by `fit`.
  """
  values = _check_values(hours, values)
  return np.array(
      [
          fit(hours, errors)
          for errors in bootstrap_size_errors(values, rng, weights, draws)
      ]
  )


def _percentiles(samples, level):
  """(low, high) order statistics of the draws (inf allowed, NaN dropped)."""
  samples = np.sort(samples[~np.isnan(samples)])
  if samples.size == 0:
    return math.nan, math.nan
  tail = (1.0 - level) / 2.0
  low = samples[int(math.floor(tail * (samples.size - 1)))]
  high = samples[int(math.ceil((1.0 - tail) * (samples.size - 1)))]
  return float(low), float(high)


def parameter_intervals(
    draws: np.ndarray, level: float = intervals.LEVEL
) -> dict[str, tuple[float, float]]:
  """{"a", "b", "c": (low, high)} percentile intervals of `bootstrap_fits`."""
  return {
      name: _percentiles(draws[:, i], level) for i, name in enumerate("abc")
  }


def multiplier(av: Fit, degraded: Fit, hours: float) -> float:
  """Equivalent-hours multiplier h_d / H at H = `hours`.

  h_d solves a_d h^-b_d + c_d = E_av(H) = a_av H^-b_av + c_av, so
  h_d = (a_d / (E_av(H) - c_d))^(1 / b_d). When the degraded asymptote
  c_d >= E_av(H) no amount of degraded data reaches the AV-grade error: the
  multiplier is inf. NaN if either fit is missing.
  """
  target = float(av(hours))
  if not (math.isfinite(target) and all(map(math.isfinite, degraded))):
    return math.nan
  if degraded.c >= target:
    return math.inf
  return (degraded.a / (target - degraded.c)) ** (1.0 / degraded.b) / hours


class Multiplier(NamedTuple):
  """An equivalent-hours multiplier with its bootstrap interval.

  Attributes:
    estimate: `multiplier` of the fits to all data (inf: never matched).
    low, high: percentile interval of the draws (high = inf where over the
      upper tail of the draws the degraded asymptote reached the AV error).
    infinite_share: share of the draws with no finite multiplier.
  """

  estimate: float
  low: float
  high: float
  infinite_share: float


def joint_bootstrap(
    hours,
    values: Sequence,
    rng: np.random.Generator,
    weights=None,
    draws: int = DRAWS,
) -> tuple[np.ndarray, np.ndarray]:
  """Bootstrap of several settings evaluated on the same S scenes, paired.

  Each draw resamples the scenes once for every setting and the seeds per
  size and setting, then fits each setting's size errors.

  Args:
    hours: (K,) training hours, shared by the settings.
    values: P arrays (K, N, S) of per-scene errors, one per setting.
    rng, weights, draws: as in `bootstrap_size_errors` (one `weights` for
      every setting: the scenes' weights).

  Returns:
    (fits (draws, P, 3) of (a, b, c), NaN where a fit failed; size errors
    (draws, P, K)).
  """
  values = [_check_values(hours, v) for v in values]
  scenes = {v.shape[2] for v in values}
  if len(scenes) != 1:
    raise ValueError(f"settings on different scene counts {sorted(scenes)}")
  sizes = np.array(
      [
          [_draw(v, weights, sw, rng) for v in values]
          for sw in _scene_weights(scenes.pop(), draws, rng)
      ]
  ).reshape(draws, len(values), len(hours))
  fits = np.array(
      [[fit(hours, e) for e in draw] for draw in sizes], np.float64
  ).reshape(draws, len(values), 3)
  return fits, sizes


def multiplier_from_draws(
    av: Fit,
    degraded: Fit,
    av_draws: np.ndarray,
    degraded_draws: np.ndarray,
    at_hours: float,
    level: float = intervals.LEVEL,
) -> Multiplier:
  """`Multiplier` of the fits to all data with the percentile interval of
  paired bootstrap fits (D, 3) of each (draw i of one paired with draw i of
  the other: the same scene resampling)."""
  samples = np.array(
      [
          multiplier(Fit(*a), Fit(*d), at_hours)
          for a, d in zip(av_draws, degraded_draws)
      ]
  )
  finite = samples[~np.isnan(samples)]
  share = float(np.mean(np.isinf(finite))) if finite.size else math.nan
  low, high = _percentiles(samples, level)
  return Multiplier(multiplier(av, degraded, at_hours), low, high, share)


def multiplier_interval(
    hours,
    av_values,
    degraded_values,
    at_hours: float,
    rng: np.random.Generator,
    weights=None,
    draws: int = DRAWS,
    level: float = intervals.LEVEL,
) -> Multiplier:
  """`multiplier` at `at_hours` with a paired bootstrap over scenes and seeds.

  Both settings were evaluated on the same S scenes, so each draw applies one
  scene resampling to both; seeds are resampled per size and setting. Args as
  in `bootstrap_fits`; av_values and degraded_values are (K, N, S) at the
  same `hours` (with the same `weights`).
  """
  av_values = _check_values(hours, av_values)
  degraded_values = _check_values(hours, degraded_values)
  fits, _ = joint_bootstrap(
      hours, [av_values, degraded_values], rng, weights, draws
  )
  return multiplier_from_draws(
      fit(hours, size_errors(av_values, weights)),
      fit(hours, size_errors(degraded_values, weights)),
      fits[:, 0],
      fits[:, 1],
      at_hours,
      level,
  )
