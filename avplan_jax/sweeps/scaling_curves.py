"""A data-scaling sweep's rows as error curves per setting, and equivalent hours.

Rows (configs/sweeps/data_scaling.py; setting and hours from each row's config,
fine-tuned rows left out) become per metric and perception a `Curve` of
per-scene values (K sizes, N seeds, S scenes) on hours shared by every
setting (`curves_of`; `METRICS`, each falling as the planner improves: val
ADE, the share of closed-loop scenes not reaching their end, collisions per
scene step). A closed-loop metric is left out at sizes where it does not
measure (`unmeasurable_sizes`); a row without per-scene data makes the
metric's curves one value per row (S = 1: the bootstrap resamples seeds).

Fits (`fit_curves`): `scaling.fit` per setting with one bootstrap shared by
every setting (`scaling.joint_bootstrap`). Equivalent hours
(`equivalent_hours`): the hours of a setting whose fit reaches the AV-grade
fit's error at H hours, with the interval of the paired draws.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple, Sequence

import numpy as np

from avplan_jax.sweeps import intervals
from avplan_jax.sweeps import measurability
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps import scaling
from avplan_jax.sweeps import survival
from avplan_jax.sweeps.run_groups import Perception

# metric -> title. not_reached: 1 per scene stopped before its end for a
# reason other than a log-replayed agent hitting the ego from behind
# (`survival.REACHED_REASONS`), i.e. 1 - completion; collision_rate:
# collisions / scene steps, weighted by steps; ade weighted by samples.
METRICS = {
    "ade": "val ADE [m]",
    "not_reached": "closed loop: share of scenes not reaching the end",
    "collision_rate": "closed loop: collisions per scene step",
}
CLOSED_LOOP_METRICS = ("not_reached", "collision_rate")


def _per_scene(row: dict, metric: str):
  """(scene ids (S,), values (S,), weights (S,)) of one row, or None."""
  if metric in ("ade", "collision_rate"):
    arrays = intervals.per_scene_arrays(row, metric)
    if arrays is None:
      return None
    ids, numerators, denominators = arrays
    with np.errstate(invalid="ignore", divide="ignore"):
      values = numerators / denominators
    return ids, values, denominators
  stops = survival.row_stops(row)
  if stops is None:
    return None
  ids = np.asarray(row["per_scene"]["closed_loop"]["scene_index"], np.int64)
  values = np.array(
      [float(s.reason not in survival.REACHED_REASONS) for s in stops]
  )
  return ids, values, np.ones_like(values)


def _flat(row: dict, metric: str) -> float:
  """The row's metric from its flat `metrics` (NaN where absent)."""
  if metric == "ade":
    return run_groups.metric_value(row, "ade")
  if metric == "collision_rate":
    counts = intervals.rate_counts(row, "collision_rate")
    return counts[0] / counts[1] if counts and counts[1] > 0 else math.nan
  scenes = run_groups.metric_value(row, "num_scenes")
  completed = run_groups.metric_value(row, "completed")
  passive = run_groups.metric_value(row, "passive_rear_collisions")
  reached = completed + (passive if math.isfinite(passive) else 0.0)
  return 1.0 - reached / scenes if scenes > 0 else math.nan


class Curve(NamedTuple):
  """One setting's per-scene values of one metric at the shared hours.

  Attributes:
    perception: the setting (`run_groups.Perception`).
    hours: (K,) training hours, shared by every curve of the metric.
    values: (K, N, S); NaN for a (size, seed) not run or not measurable.
    weights: (S,) per-scene weights (the scenes' mean over rows).
    seeds: (K,) seeds run at each size.
  """

  perception: Perception
  hours: np.ndarray
  values: np.ndarray
  weights: np.ndarray
  seeds: np.ndarray

  @property
  def label(self) -> str:
    return self.perception.label()

  def measured(self) -> np.ndarray:
    """(K,) whether any seed has a value at that size."""
    return np.isfinite(self.values).any(axis=(1, 2))

  def size_errors(self) -> np.ndarray:
    """(K,) the weighted scene mean per seed, averaged over seeds."""
    return _quiet(scaling.size_errors, self.values, self.weights)


def _quiet(function, *args, **kwargs):
  """Calls `function` with numpy's all-NaN slice warnings silenced: a size
  no seed of a bootstrap draw measured is NaN, and the fit drops it."""
  with warnings.catch_warnings():
    warnings.simplefilter("ignore", RuntimeWarning)
    return function(*args, **kwargs)


def base_rows(rows: Sequence[dict]) -> list[dict]:
  """The rows of models that were not fine-tuned."""
  return [r for r in rows if not run_groups.setting_of(r).finetune]


def unmeasurable_sizes(rows: Sequence[dict]) -> dict[float, str]:
  """{hours: why} of the sizes whose AV-grade rows fail the closed-loop
  measurability rule (`measurability.not_measurable_reason`)."""
  by_hours: dict[float, list[dict]] = {}
  for row in base_rows(rows):
    setting = run_groups.setting_of(row)
    if setting.perception.is_av_grade:
      by_hours.setdefault(setting.train_hours, []).append(row)
  out = {}
  for hours, av_rows in sorted(by_hours.items()):
    reason = measurability.not_measurable_reason(av_rows)
    if reason:
      out[hours] = reason
  return out


def curves_of(rows: Sequence[dict], metric: str) -> dict[Perception, Curve]:
  """{perception: Curve} of `metric` over the base rows, AV-grade first.

  Scenes: those every row with per-scene data evaluated (by scene id); if
  any row lacks per-scene data, every curve of the metric uses one value
  per row (S = 1). A closed-loop metric is NaN at `unmeasurable_sizes`.

  Raises:
    KeyError: an unknown metric.
  """
  if metric not in METRICS:
    raise KeyError(f"unknown scaling metric {metric!r}; known: {list(METRICS)}")
  rows = base_rows(rows)
  if not rows:
    return {}
  settings = [run_groups.setting_of(r) for r in rows]
  hours = np.array(sorted({s.train_hours for s in settings}))
  seeds = sorted({int(r["seed"]) for r in rows})
  skipped = unmeasurable_sizes(rows) if metric in CLOSED_LOOP_METRICS else {}
  per_scene = [_per_scene(r, metric) for r in rows]
  if all(p is not None for p in per_scene):
    scenes = sorted(set.intersection(*(set(p[0].tolist()) for p in per_scene)))
  else:
    scenes = []
  order = sorted(
      {s.perception for s in settings}, key=lambda p: (not p.is_av_grade, p)
  )
  values = {
      p: np.full((hours.size, len(seeds), max(len(scenes), 1)), np.nan)
      for p in order
  }
  weights = []
  for row, setting, scene_data in zip(rows, settings, per_scene):
    if setting.train_hours in skipped:
      continue
    k = int(np.searchsorted(hours, setting.train_hours))
    n = seeds.index(int(row["seed"]))
    if scenes:
      ids, row_values, row_weights = scene_data
      position = {int(i): j for j, i in enumerate(ids.tolist())}
      pick = [position[s] for s in scenes]
      values[setting.perception][k, n] = row_values[pick]
      weights.append(row_weights[pick])
    else:
      values[setting.perception][k, n, 0] = _flat(row, metric)
  scene_weights = (
      np.mean(weights, axis=0) if weights else np.ones(max(len(scenes), 1))
  )
  return {
      p: Curve(
          perception=p,
          hours=hours,
          values=values[p],
          weights=scene_weights,
          seeds=np.isfinite(values[p]).any(axis=2).sum(axis=1),
      )
      for p in order
  }


class FittedCurve(NamedTuple):
  """A curve's fit to all its data and its bootstrap.

  Attributes:
    fit: `scaling.Fit` of the size errors (NO_FIT with < 3 measured sizes).
    draws: (D, 3) bootstrap (a, b, c); NaN rows where a draw's fit failed.
    errors: (K,) the size errors the fit went through.
    error_low, error_high: (K,) percentile interval of each size's error
      over the draws (the points' bars).
  """

  fit: scaling.Fit
  draws: np.ndarray
  errors: np.ndarray
  error_low: np.ndarray
  error_high: np.ndarray


def fit_curves(
    curves: dict[Perception, Curve],
    rng: np.random.Generator,
    draws: int = scaling.DRAWS,
    level: float = intervals.LEVEL,
) -> dict[Perception, FittedCurve]:
  """`scaling.fit` of each curve with `scaling.joint_bootstrap` over all of
  them (curves of one metric from `curves_of`: the same hours and scenes),
  so draw i of every setting shares one scene resampling, which pairs the
  settings' draws for `equivalent_hours`; each size's interval is the
  percentiles of its error over the draws."""
  order = list(curves)
  if not order:
    return {}
  first = curves[order[0]]
  fits, sizes = _quiet(
      scaling.joint_bootstrap,
      first.hours,
      [curves[p].values for p in order],
      rng,
      first.weights,
      draws,
  )
  tail = 100 * (1 - level) / 2
  out = {}
  for i, perception in enumerate(order):
    curve = curves[perception]
    errors = curve.size_errors()
    low, high = (
        _quiet(np.nanpercentile, sizes[:, i], q, axis=0)
        for q in (tail, 100 - tail)
    )
    out[perception] = FittedCurve(
        scaling.fit(curve.hours, errors), fits[:, i], errors, low, high
    )
  return out


def band(
    draws: np.ndarray, hours: np.ndarray, level: float = intervals.LEVEL
) -> tuple[np.ndarray, np.ndarray]:
  """Pointwise (low, high) of the bootstrap fits' errors at `hours` (M,)."""
  good = np.all(np.isfinite(draws), axis=1)
  if not good.any():
    nan = np.full(np.shape(hours), np.nan)
    return nan, nan
  a, b, c = (draws[good, i][:, None] for i in range(3))
  curves = a * np.asarray(hours, np.float64)[None, :] ** -b + c
  tail = 100 * (1 - level) / 2
  return (
      np.percentile(curves, tail, axis=0),
      np.percentile(curves, 100 - tail, axis=0),
  )


class Equivalent(NamedTuple):
  """Hours of a setting that match the AV-grade fit at `at_hours`.

  Attributes:
    at_hours: the AV-grade training hours matched.
    hours, low, high: the setting's equivalent hours with their interval
      (inf: its fitted floor lies at or above the AV-grade error; NaN: no fit).
    never_share: share of the bootstrap draws with no finite answer.
    measured_range: (fewest, most) hours the setting was measured at.
  """

  at_hours: float
  hours: float
  low: float
  high: float
  never_share: float
  measured_range: tuple[float, float]

  @property
  def beyond_range(self) -> bool:
    """The estimate lies outside the hours measured (an extrapolation)."""
    lo, hi = self.measured_range
    slack = 1e-6  # the hours asked for, reached through a fit's round trip
    inside = lo * (1 - slack) <= self.hours <= hi * (1 + slack)
    return math.isfinite(self.hours) and not inside

  @property
  def multiplier(self) -> float:
    return self.hours / self.at_hours

  def text(self) -> str:
    """E.g. "3.2 h [2.1, 5.0] (3.2x)", "beyond the range measured (fit: ...)",
    "never within the fit (its floor ...)"."""
    if math.isnan(self.hours):
      return "no fit (fewer than 3 measured sizes, or the fit failed)"
    if math.isinf(self.hours):
      return (
          "never: the fitted floor lies at or above the AV-grade error "
          f"({100 * self.never_share:.0f} % of draws)"
      )
    high = "inf" if math.isinf(self.high) else f"{self.high:.3g}"
    value = (
        f"{self.hours:.3g} h [{self.low:.3g}, {high}] "
        f"({self.multiplier:.3g}x)"
    )
    if self.beyond_range:
      lo, hi = self.measured_range
      return f"beyond the range measured ({lo:g}-{hi:g} h; fit: {value})"
    return value


def equivalent_hours(
    other: Curve,
    av_fit: FittedCurve,
    other_fit: FittedCurve,
    at_hours: float,
    level: float = intervals.LEVEL,
) -> Equivalent:
  """`Equivalent` of the setting of `other` against the AV-grade fit at
  `at_hours`, from two `fit_curves` results of one call (paired draws:
  `scaling.multiplier_from_draws`)."""
  measured = other.hours[other.measured()]
  span = (
      (float(measured.min()), float(measured.max()))
      if measured.size
      else (math.nan, math.nan)
  )
  result = scaling.multiplier_from_draws(
      av_fit.fit,
      other_fit.fit,
      av_fit.draws,
      other_fit.draws,
      at_hours,
      level,
  )
  return Equivalent(
      at_hours=at_hours,
      hours=result.estimate * at_hours,
      low=result.low * at_hours,
      high=result.high * at_hours,
      never_share=result.infinite_share,
      measured_range=span,
  )
