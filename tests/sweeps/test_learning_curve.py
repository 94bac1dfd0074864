"""The step-budget and data-size rules on constructed learning curves."""

import pytest

from avplan_jax.sweeps import learning_curve
from avplan_jax.sweeps.learning_curve import Point


def _points(hours, ade_by_steps, seed_offsets=(-0.01, 0.01)):
  """Pilot points of one size: seeds spread symmetrically about the ADE."""
  return [
      Point(hours, steps, seed, ade + offset, seconds=0.5 * steps)
      for steps, ade in ade_by_steps.items()
      for seed, offset in enumerate(seed_offsets)
  ]


def test_seed_means_average_over_seeds():
  means = learning_curve.seed_means(_points(1.0, {100: 2.0, 400: 1.5}))
  assert means == {1.0: {100: pytest.approx(2.0), 400: pytest.approx(1.5)}}


def test_the_smallest_budget_within_5_percent_with_4x_tried_is_chosen():
  # best 1.00 at 3200; 1.04 at 800 is within 5 % and 3200 = 4 x 800 was tried;
  # 1.10 at 400 is not within 5 %.
  curve = {200: 1.5, 400: 1.10, 800: 1.04, 1600: 1.01, 3200: 1.00}
  assert learning_curve.budget_of_curve(curve) == 800


def test_a_budget_without_one_4x_larger_cannot_qualify():
  # 1600 is within 5 % of the best but only 2x (3200) was tried above it.
  curve = {400: 1.2, 1600: 1.02, 3200: 1.00}
  assert learning_curve.budget_of_curve(curve) is None
  assert learning_curve.budget_of_curve({}) is None


def test_a_budget_better_than_a_larger_one_still_counts_4x_larger():
  # Overfitting: the best is 400; 400 qualifies as 1600 >= 4 x 400 was tried.
  curve = {100: 1.3, 400: 0.95, 1600: 1.0}
  assert learning_curve.budget_of_curve(curve) == 400


def test_step_budgets_per_size():
  points = _points(1.0, {100: 1.5, 400: 1.02, 1600: 1.0}) + _points(
      10.0, {100: 1.5, 400: 1.2, 1600: 1.0}
  )
  assert learning_curve.step_budgets(points) == {1.0: 400, 10.0: None}


def test_the_largest_size_whose_runs_fit_the_budget():
  seconds = {1.0: 100.0, 10.0: 900.0, 100.0: 9000.0}
  # 3 runs per size in 3000 s: 10 h (2700 s) fits, 100 h (27000 s) does not.
  assert learning_curve.largest_affordable_size(seconds, 3, 3000.0) == 10.0
  assert learning_curve.largest_affordable_size(seconds, 3, 299.0) is None


def test_seconds_per_step_is_the_pilots_median_rate():
  points = _points(1.0, {100: 1.5, 400: 1.0})
  assert learning_curve.seconds_per_step(points) == pytest.approx(0.5)
