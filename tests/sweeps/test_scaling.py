"""Saturating power-law fits and equivalent-hours multipliers."""

import math

import numpy as np
import pytest

from avplan_jax.sweeps import scaling
from avplan_jax.sweeps.scaling import Fit

HOURS = np.array([0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0])
TRUE = Fit(2.0, 0.5, 0.3)


def _per_scene(law, rng, seeds=3, scenes=20, noise=0.02):
  """(K, N, S) per-scene errors: the law plus per-scene difficulty (shared by
  every model) and per-seed noise."""
  difficulty = rng.normal(0.0, 0.05, scenes)
  seed_noise = rng.normal(0.0, noise, (HOURS.size, seeds, 1))
  return law(HOURS)[:, None, None] + difficulty + seed_noise


def test_the_fit_recovers_known_parameters_from_noisy_points():
  rng = np.random.default_rng(0)
  errors = TRUE(HOURS) + rng.normal(0.0, 0.01, HOURS.size)
  fitted = scaling.fit(HOURS, errors)
  np.testing.assert_allclose(fitted, TRUE, atol=0.08)
  assert fitted.a > 0 and fitted.b > 0 and fitted.c >= 0


def test_too_few_points_give_no_fit():
  assert all(math.isnan(p) for p in scaling.fit([1.0, 2.0], [1.0, 0.8]))


def test_bootstrap_intervals_hold_the_true_parameters():
  rng = np.random.default_rng(1)
  values = _per_scene(TRUE, rng)
  draws = scaling.bootstrap_fits(HOURS, values, rng, draws=200)
  assert draws.shape == (200, 3)
  bounds = scaling.parameter_intervals(draws)
  for name, true in zip("abc", TRUE):
    low, high = bounds[name]
    assert low <= true <= high, (name, low, high)


def test_the_multiplier_is_what_the_algebra_says():
  # E_av(4 h) = 1 * 4^-0.5 + 0.5 = 1.0; degraded: 2 h^-0.5 + 0.6 = 1.0 at
  # h = (2 / 0.4)^2 = 25 h, i.e. 6.25 x the 4 h.
  av, degraded = Fit(1.0, 0.5, 0.5), Fit(2.0, 0.5, 0.6)
  assert scaling.multiplier(av, degraded, 4.0) == pytest.approx(6.25)
  assert scaling.multiplier(av, av, 4.0) == pytest.approx(1.0)


def test_an_asymptote_at_or_above_the_av_error_is_never_matched():
  av = Fit(1.0, 0.5, 0.5)
  assert scaling.multiplier(av, Fit(2.0, 0.5, 1.0), 4.0) == math.inf
  assert scaling.multiplier(av, Fit(2.0, 0.5, 1.2), 4.0) == math.inf
  assert math.isnan(scaling.multiplier(av, scaling.NO_FIT, 4.0))


def test_the_multiplier_interval_brackets_the_constructed_value():
  rng = np.random.default_rng(2)
  av, degraded = Fit(1.0, 0.5, 0.5), Fit(2.0, 0.5, 0.6)
  values_av = _per_scene(av, rng, noise=0.005)
  values_degraded = _per_scene(degraded, rng, noise=0.005)
  result = scaling.multiplier_interval(
      HOURS, values_av, values_degraded, 4.0, rng, draws=200
  )
  assert result.low <= 6.25 <= result.high
  assert result.estimate == pytest.approx(6.25, rel=0.3)
  assert result.infinite_share == 0.0


def test_a_degraded_setting_that_saturates_high_gives_inf():
  rng = np.random.default_rng(3)
  av, degraded = Fit(1.0, 0.5, 0.2), Fit(1.0, 0.5, 1.5)
  result = scaling.multiplier_interval(
      HOURS,
      _per_scene(av, rng, noise=0.005),
      _per_scene(degraded, rng, noise=0.005),
      16.0,
      rng,
      draws=50,
  )
  assert result.estimate == math.inf and result.high == math.inf
  assert result.infinite_share == 1.0


def test_values_of_the_wrong_shape_are_refused():
  with pytest.raises(ValueError, match="K sizes, N seeds, S scenes"):
    scaling.bootstrap_fits(
        HOURS, np.ones((HOURS.size, 3)), np.random.default_rng(0)
    )
