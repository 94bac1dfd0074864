"""Minimum detectable effects: what an "inconclusive" check could have seen.

An interval that holds 0 says nothing on its own about how large an effect
could hide in it. The minimum detectable effect (MDE) is the smallest true
effect a check of this size finds with probability `POWER` by a two-sided test
at the intervals' level (`intervals.LEVEL`), so an inconclusive verdict can
read "no effect larger than X" instead of just "inconclusive".

* `paired_mde`: from the paired-by-seed differences' sample std and n seeds.
* `mde_from_half_width`: from a t interval's half-width, where a check has only
  its interval.
* `rate_difference_mde`: from the event counts and exposures of two Poisson
  rates (normal approximation).

Each function's docstring gives its formula and assumptions.
"""

from __future__ import annotations

import math

from avplan_jax.sweeps import intervals

POWER = 0.8

# scipy.stats is imported inside the functions that use it, as in intervals.py:
# its ~1 s of CPU would otherwise be paid by every command that imports the
# study's findings, at start-up.


def _alpha(level: float) -> float:
  return 1.0 - level


def paired_mde(
    std: float, seeds: int, level: float = intervals.LEVEL, power: float = POWER
) -> float:
  """MDE of a paired-by-seed contrast: (t_{1-a/2,n-1} + t_{power,n-1}) s / sqrt(n).

  Args:
    std: sample std (ddof 1) s of the n per-seed paired differences.
    seeds: n, the number of seeds (pairs).
    level: two-sided confidence level 1 - a of the test.
    power: wanted probability of detecting the effect.

  Returns:
    The effect (in the metric's unit) detected with probability `power`; NaN
    with fewer than 2 seeds or a non-finite std.

  Assumptions: the differences are independent across seeds and normal with a
  common std, estimated by s (the usual approximation to the noncentral t: the
  test statistic is shifted by delta sqrt(n) / s and the far tail ignored).
  """
  if seeds < 2 or not math.isfinite(std):
    return math.nan
  from scipy import stats  # pylint: disable=import-outside-toplevel

  dof = seeds - 1
  t_alpha = float(stats.t.ppf(1.0 - _alpha(level) / 2.0, dof))
  t_power = float(stats.t.ppf(power, dof))
  return (t_alpha + t_power) * std / math.sqrt(seeds)


def mde_from_half_width(
    half_width: float,
    seeds: int,
    level: float = intervals.LEVEL,
    power: float = POWER,
) -> float:
  """MDE from a t interval's half-width h: h (1 + t_{power,n-1} / t_{1-a/2,n-1}).

  h = t_{1-a/2,n-1} s / sqrt(n), so s / sqrt(n) = h / t_{1-a/2,n-1} and
  `paired_mde` follows. For the study's intervals (scene bootstrap in
  quadrature with the t term over seeds) h is wider than the t term alone, so
  this treats the whole half-width as if it had n - 1 degrees of freedom: an
  approximation that errs toward a larger MDE (the normal scene part has
  thinner tails than t). NaN with fewer than 2 seeds or a non-finite h.
  """
  if seeds < 2 or not math.isfinite(half_width):
    return math.nan
  from scipy import stats  # pylint: disable=import-outside-toplevel

  dof = seeds - 1
  t_alpha = float(stats.t.ppf(1.0 - _alpha(level) / 2.0, dof))
  t_power = float(stats.t.ppf(power, dof))
  return half_width * (1.0 + t_power / t_alpha)


def rate_difference_mde(
    events_1: float,
    exposure_1: float,
    events_2: float,
    exposure_2: float,
    level: float = intervals.LEVEL,
    power: float = POWER,
) -> float:
  """Approximate MDE of r1 - r2, two Poisson rates r = events / exposure.

  Normal approximation: Var(r_i) = r_i / E_i, estimated by k_i / E_i^2, so
  SE = sqrt(k1 / E1^2 + k2 / E2^2) and MDE = (z_{1-a/2} + z_{power}) SE.
  Assumptions: counts are Poisson (events independent, constant rate over the
  exposure) and large enough for the normal approximation (a few tens); the
  SE is taken at the observed rates, not under the alternative. Where both
  counts are 0 the SE is 0 and says nothing, so the MDE of one event in the
  smaller exposure is used instead (k = 1 in each cell). NaN for an exposure
  <= 0.

  Args:
    events_1, events_2: event counts k (e.g. collisions) of the two cells.
    exposure_1, exposure_2: their denominators E (e.g. scene steps).
  """
  if exposure_1 <= 0 or exposure_2 <= 0:
    return math.nan
  if events_1 == 0 and events_2 == 0:
    events_1 = events_2 = 1.0
  se = math.sqrt(events_1 / exposure_1**2 + events_2 / exposure_2**2)
  from scipy import stats  # pylint: disable=import-outside-toplevel

  z_alpha = float(stats.norm.ppf(1.0 - _alpha(level) / 2.0))
  z_power = float(stats.norm.ppf(power))
  return (z_alpha + z_power) * se
