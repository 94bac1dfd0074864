"""Minimum detectable effects pinned on cases worked out by hand."""

import math

import pytest

from avplan_jax.sweeps import power

# Table quantiles of Student's t with 4 degrees of freedom (n = 5 seeds).
T_975_4 = 2.7764451
T_80_4 = 0.9409646
Z_975, Z_80 = 1.9599640, 0.8416212


def test_paired_mde_of_five_seeds_with_std_0_2():
  # (2.7764 + 0.9410) * 0.2 / sqrt(5) = 3.7174 * 0.08944 = 0.3325 m
  expected = (T_975_4 + T_80_4) * 0.2 / math.sqrt(5)
  assert expected == pytest.approx(0.33250, abs=1e-5)
  assert power.paired_mde(0.2, 5) == pytest.approx(expected, rel=1e-6)


def test_mde_from_the_half_width_agrees_with_the_std_form():
  half_width = T_975_4 * 0.2 / math.sqrt(5)  # 0.2483 m
  mde = power.mde_from_half_width(half_width, 5)
  assert mde == pytest.approx(half_width * (1 + T_80_4 / T_975_4), rel=1e-6)
  assert mde == pytest.approx(power.paired_mde(0.2, 5), rel=1e-6)


def test_more_power_or_more_seeds_moves_the_mde_the_right_way():
  assert power.paired_mde(0.2, 5, power=0.9) > power.paired_mde(0.2, 5)
  assert power.paired_mde(0.2, 20) < power.paired_mde(0.2, 5)


def test_one_seed_has_no_mde():
  assert math.isnan(power.paired_mde(0.2, 1))
  assert math.isnan(power.mde_from_half_width(0.3, 1))
  assert math.isnan(power.mde_from_half_width(math.nan, 5))


def test_rate_difference_mde_by_hand():
  # 40 events in 10000 steps vs 20 in 8000: SE = sqrt(40/1e8 + 20/6.4e7)
  se = math.sqrt(40 / 10000**2 + 20 / 8000**2)  # 8.441e-4
  expected = (Z_975 + Z_80) * se  # 2.8016 * 8.441e-4 = 2.365e-3
  assert expected == pytest.approx(2.365e-3, rel=1e-3)
  mde = power.rate_difference_mde(40, 10000, 20, 8000)
  assert mde == pytest.approx(expected, rel=1e-6)


def test_rate_difference_mde_without_events_uses_one_event_each():
  assert power.rate_difference_mde(0, 100, 0, 100) == pytest.approx(
      power.rate_difference_mde(1, 100, 1, 100)
  )
  assert math.isnan(power.rate_difference_mde(1, 0, 1, 100))
