"""Confidence intervals pinned on known cases (textbook values, constructed sets)."""

import math

import numpy as np
import pytest

from avplan_jax.sweeps import intervals
from avplan_jax.sweeps.intervals import Term


def test_wilson_known_values():
  # z = 1.95996: 0/10 -> upper z^2 / (n + z^2); 5/10 symmetric.
  np.testing.assert_allclose(
      intervals.wilson_interval(0, 10), (0.0, 0.27753), atol=1e-5
  )
  np.testing.assert_allclose(
      intervals.wilson_interval(5, 10), (0.23659, 0.76341), atol=1e-5
  )
  assert all(math.isnan(v) for v in intervals.wilson_interval(0, 0))


def test_garwood_known_values():
  # The exact Poisson table (e.g. Garwood 1936; Ulm 1990).
  np.testing.assert_allclose(
      intervals.poisson_interval(0), (0.0, 3.68888), atol=1e-4
  )
  np.testing.assert_allclose(
      intervals.poisson_interval(1), (0.02532, 5.57164), atol=1e-4
  )
  np.testing.assert_allclose(
      intervals.poisson_interval(10), (4.79539, 18.39036), atol=1e-4
  )


def test_newcombe_difference_textbook_example():
  # Newcombe (1998), example (a): 56/70 - 48/80 = 0.2, 95 % CI 0.0524 to 0.3339.
  iv = intervals.proportion_difference_interval(56, 70, 48, 80)
  assert iv.estimate == pytest.approx(0.2)
  np.testing.assert_allclose((iv.low, iv.high), (0.0524, 0.3339), atol=1e-4)


def _row(value, per_scene=None, metric="ade", **metrics):
  row = {"run": "r", "metrics": {metric: value, **metrics}}
  if per_scene is not None:
    ids, numerators, counts = per_scene
    row["per_scene"] = {
        "open_loop": {
            "scene_index": list(ids),
            "ade_sum": list(numerators),
            "fde_sum": list(numerators),
            "num_samples": list(counts),
        }
    }
  return row


def test_seed_part_is_a_student_t_interval():
  rows = tuple(_row(v) for v in (1.0, 2.0, 3.0))  # no per-scene data
  iv = intervals.contrast_interval([Term(1.0, rows)], "ade")
  half = 4.302653 * 1.0 / math.sqrt(3.0)  # t(0.975, 2) * s / sqrt(n)
  np.testing.assert_allclose(
      (iv.estimate, iv.low, iv.high), (2.0, 2 - half, 2 + half), rtol=1e-6
  )
  assert (iv.seeds, iv.scenes, iv.seed_noise) == (3, 0, True)
  # Two independent cells: the standard errors add in quadrature.
  other = tuple(_row(v) for v in (1.0, 2.0, 3.0))
  diff = intervals.contrast_interval(
      [Term(1.0, rows), Term(-1.0, other)], "ade"
  )
  assert diff.estimate == 0.0
  np.testing.assert_allclose(diff.half_width, half * math.sqrt(2.0), rtol=1e-6)
  # One cell entering twice is one training, not two: its terms are merged.
  twice = intervals.contrast_interval(
      [Term(1.5, rows), Term(-0.5, rows)], "ade"
  )
  np.testing.assert_allclose((twice.estimate, twice.half_width), (2.0, half))


def test_one_seed_without_scenes_has_no_bounds():
  iv = intervals.contrast_interval([Term(1.0, (_row(1.5),))], "ade")
  assert iv.estimate == 1.5 and not iv.bounded and iv.sign() == 0
  assert (iv.seeds, iv.seed_noise) == (1, False)
  assert intervals.contrast_interval([Term(1.0, (_row(math.nan),))], "ade") == (
      intervals.NO_VALUE
  )


def test_scene_bootstrap_of_a_mean_of_zeros_and_ones():
  # 400 scenes of one sample each, half error 0 and half 1: the bootstrap mean
  # is Binomial(400, 1/2) / 400, whose 95 % interval is 0.5 +- 1.96 * 0.025.
  ids = np.arange(400)
  errors = np.tile([0.0, 1.0], 200)
  iv = intervals.contrast_interval(
      [Term(1.0, (_row(0.5, (ids, errors, np.ones(400))),))], "ade"
  )
  assert iv.estimate == 0.5 and iv.scenes == 400 and not iv.seed_noise
  np.testing.assert_allclose((iv.low, iv.high), (0.451, 0.549), atol=0.006)


def test_paired_bootstrap_cancels_shared_scene_difficulty():
  # Cell B is cell A plus 0.25 m in every scene: each draw's difference is
  # exactly 0.25, however different the scenes are; unpaired it would be wide.
  rng = np.random.default_rng(3)
  ids, counts = np.arange(50), rng.integers(5, 20, 50).astype(float)
  per_sample = rng.uniform(0.5, 3.0, 50)
  a_sums, b_sums = per_sample * counts, (per_sample + 0.25) * counts
  a = _row(a_sums.sum() / counts.sum(), (ids, a_sums, counts))
  b = _row(b_sums.sum() / counts.sum(), (ids, b_sums, counts))
  diff = intervals.contrast_interval([Term(1.0, (b,)), Term(-1.0, (a,))], "ade")
  np.testing.assert_allclose(
      (diff.estimate, diff.low, diff.high), (0.25,) * 3, atol=1e-12
  )
  assert diff.sign() == 1
  single = intervals.contrast_interval([Term(1.0, (a,))], "ade")
  assert single.half_width > 0.1


def test_scene_and_seed_parts_add_in_quadrature():
  ids = np.arange(400)
  errors = np.tile([0.0, 1.0], 200)
  rows = tuple(
      _row(0.5 + d, (ids, errors + d, np.ones(400))) for d in (-0.1, 0.1)
  )
  iv = intervals.contrast_interval([Term(1.0, rows)], "ade")
  scene_only = intervals.contrast_interval([Term(1.0, rows[:1])], "ade")
  h_seed = 12.7062 * np.std([0.4, 0.6], ddof=1) / math.sqrt(2.0)
  assert iv.seed_noise and iv.scenes == 400
  np.testing.assert_allclose(
      iv.high - iv.estimate,
      math.hypot(scene_only.high - 0.4, h_seed),
      rtol=2e-3,
  )


def test_rate_interval_pools_seeds_and_prefers_scene_steps():
  rows = [
      {
          "metrics": {
              "collision_rate": 0.01,
              "collisions": 4,
              "steps": 400,
              "scene_steps": 500,
          }
      },
      {
          "metrics": {
              "collision_rate": 0.01,
              "collisions": 6,
              "steps": 600,
              "scene_steps": 500,
          }
      },
  ]
  iv = intervals.rate_interval(rows, "collision_rate")
  np.testing.assert_allclose(
      (iv.estimate, iv.low, iv.high), (0.01, 4.79539e-3, 18.39036e-3), rtol=1e-4
  )
  assert (iv.events, iv.seeds) == (10, 2)
  old = intervals.rate_interval(
      [{"metrics": {"collisions": 0, "steps": 100}}], "collision_rate"
  )
  np.testing.assert_allclose(
      (old.estimate, old.low, old.high), (0, 0, 0.0368888), rtol=1e-4
  )
  # Rate contrasts of rows without per-scene counts: Poisson variance of the
  # counts (normal approximation) in place of the scene bootstrap.
  one = [
      {
          "run": "a",
          "metrics": {"collision_rate": 0.01, "collisions": 10, "steps": 1000},
      }
  ]
  iv = intervals.contrast_interval([Term(1.0, tuple(one))], "collision_rate")
  np.testing.assert_allclose(
      iv.half_width, 1.959964 * math.sqrt(10) / 1000, rtol=1e-6
  )
  reactive = intervals.rate_interval(
      [{"metrics": {"reactive_collisions": 1, "reactive_scene_steps": 10}}],
      "reactive_collision_rate",
  )
  assert reactive.estimate == 0.1
  assert intervals.rate_interval([{"metrics": {}}], "collision_rate") == (
      intervals.NO_VALUE
  )


def test_per_scene_arrays_read_reactive_variants_either_way():
  counts = {
      "scene_index": [0, 1],
      "collisions": [1, 0],
      "scene_steps": [10, 20],
      "reactive_collisions": [0, 1],
      "reactive_scene_steps": [12, 20],
  }
  row = {
      "per_scene": {
          "closed_loop": counts,
          "reactive_closed_loop": {
              "scene_index": [0, 1],
              "collisions": [1, 1],
              "simulated_steps": [5, 5],
          },
      }
  }
  ids, events, steps = intervals.per_scene_arrays(
      row, "reactive_collision_rate"
  )
  np.testing.assert_array_equal(events, [1, 1])  # its own part first
  np.testing.assert_array_equal(
      steps, [5, 5]
  )  # simulated steps where no scene_steps
  del row["per_scene"]["reactive_closed_loop"]
  _, events, steps = intervals.per_scene_arrays(row, "reactive_collision_rate")
  np.testing.assert_array_equal(events, [0, 1])
  np.testing.assert_array_equal(steps, [12, 20])
  assert intervals.per_scene_arrays(row, "num_scenes") is None


def test_level_interval_is_held_at_zero_contrasts_are_not():
  # Seeds 0.1, 0.2, 3.0: mean 1.1, t(2) half-width 4.303 * 1.646 / sqrt(3) =
  # 4.09, so the unbounded low is about -2.99, a value no ADE can take.
  rows = tuple(_row(v) for v in (0.1, 0.2, 3.0))
  unbounded = intervals.contrast_interval([Term(1.0, rows)], "ade")
  assert unbounded.low < -2.9
  level = intervals.level_interval([Term(1.0, rows)], "ade")
  assert level.low == 0.0
  assert (level.estimate, level.high) == (unbounded.estimate, unbounded.high)
  assert intervals.metric_interval(rows, "ade").low == 0.0
  # A level whose interval stays above 0 is unchanged.
  narrow = tuple(_row(v) for v in (1.0, 1.1, 1.2))
  assert intervals.level_interval([Term(1.0, narrow)], "ade") == (
      intervals.contrast_interval([Term(1.0, narrow)], "ade")
  )
  # A difference keeps its negative bound: its sign is the finding.
  with pytest.raises(ValueError, match="contrast_interval"):
    intervals.level_interval([Term(1.0, rows), Term(-1.0, narrow)], "ade")


def _rate_row(collisions, steps, before=None):
  """A row of `collisions` in `steps` scene steps (and before fine-tuning)."""
  row = {
      "run": f"r{collisions}",
      "metrics": {
          "collision_rate": collisions / steps,
          "collisions": collisions,
          "scene_steps": steps,
      },
  }
  if before is not None:
    row["metrics_before_finetune"] = {
        "collision_rate": before / steps,
        "collisions": before,
        "scene_steps": steps,
    }
  return row


def test_a_cells_rate_has_one_interval_in_every_view():
  # 23 collisions over 3 seeds spread 1 / 2 / 20: the t term over seeds alone
  # reaches below 0, yet 23 events cannot come from a rate of 0. Every view of
  # the cell (its summary interval, a level of it, its model before
  # fine-tuning) reads the Garwood interval of the 23 events.
  steps = 8892
  rows = tuple(_rate_row(k, steps, before=k) for k in (1, 2, 20))
  low, high = intervals.poisson_interval(23)
  exposure = 3 * steps
  expected = (23 / exposure, low / exposure, high / exposure)
  views = (
      intervals.metric_interval(rows, "collision_rate"),
      intervals.level_interval([Term(1.0, rows)], "collision_rate"),
      intervals.level_interval(
          [Term(0.5, rows), Term(0.5, rows)], "collision_rate"
      ),
      intervals.metric_interval(rows, "collision_rate", before_finetune=True),
      intervals.level_interval([Term(1.0, rows, True)], "collision_rate"),
  )
  for view in views:
    np.testing.assert_allclose(
        (view.estimate, view.low, view.high), expected, rtol=1e-12
    )
    assert (view.events, view.seeds) == (23, 3)
  assert views[0].low > 0.0
  # What the fine-tuning table used to show: the seed term, held at 0.
  spread = intervals.contrast_interval([Term(1.0, rows)], "collision_rate")
  assert spread.low < 0.0
  # A mean over several cells is another number, with its own interval.
  other = tuple(_rate_row(k, steps) for k in (5, 6, 7))
  mean = intervals.level_interval(
      [Term(0.5, rows), Term(0.5, other)], "collision_rate"
  )
  assert mean.events == -1 and mean.low >= 0.0


def test_proportions_pooled_over_seeds_add_the_seed_spread():
  # Seeds 10/100, 20/100, 30/100: pooled 60/300; shares' std 0.1.
  counts = [(10, 100), (20, 100), (30, 100)]
  iv = intervals.proportion_with_seeds(counts)
  low, high = intervals.wilson_interval(60, 300)
  seed_part = 4.302653 * 0.1 / math.sqrt(3)
  np.testing.assert_allclose(
      (iv.estimate, iv.low, iv.high),
      (0.2, 0.0, 0.2 + math.hypot(high - 0.2, seed_part)),  # low held at 0
      rtol=1e-6,
  )
  assert 0.2 - math.hypot(0.2 - low, seed_part) < 0
  assert (iv.seeds, iv.seed_noise) == (3, True)
  # One seed: the Wilson interval alone, training noise not in it.
  one = intervals.proportion_with_seeds([(20, 100)])
  assert (one.low, one.high) == intervals.wilson_interval(20, 100)
  assert not one.seed_noise
  # A difference: Newcombe's pooled interval, both cells' spreads added.
  other = [(20, 100), (20, 100), (20, 100)]  # no spread
  diff = intervals.proportion_difference_with_seeds(counts, other)
  pooled = intervals.proportion_difference_interval(60, 300, 60, 300)
  assert diff.estimate == pytest.approx(0.0)
  np.testing.assert_allclose(
      (diff.low, diff.high),
      (-math.hypot(-pooled.low, seed_part), math.hypot(pooled.high, seed_part)),
      rtol=1e-6,
  )


def _seeded(values, seeds=None):
  rows = []
  for seed, value in zip(
      seeds if seeds is not None else range(len(values)), values
  ):
    row = _row(value)
    row["seed"] = seed
    rows.append(row)
  return tuple(rows)


def test_paired_seeds_take_the_t_interval_of_the_per_seed_differences():
  # Seeds differ a lot (their worlds), the cells of a seed little.
  av, degraded = _seeded([1.0, 2.0, 3.0]), _seeded([1.1, 2.1, 3.3])
  terms = [Term(1.0, degraded), Term(-1.0, av)]
  paired = intervals.contrast_interval(terms, "ade", pair_seeds=True)
  differences = np.array([0.1, 0.1, 0.3])
  half = 4.302653 * differences.std(ddof=1) / math.sqrt(3.0)
  np.testing.assert_allclose(paired.estimate, differences.mean(), rtol=1e-9)
  np.testing.assert_allclose(paired.half_width, half, rtol=1e-6)
  assert paired.paired_seeds and paired.seeds == 3
  # Unpaired, the seeds' spread stays in: the same contrast is 8x wider.
  independent = intervals.contrast_interval(terms, "ade")
  assert not independent.paired_seeds
  assert independent.half_width > 8 * paired.half_width


def test_pairing_falls_back_where_the_cells_do_not_share_their_seeds():
  av = _seeded([1.0, 2.0, 3.0])
  for other in (
      _seeded([1.1, 2.1, 3.3], seeds=[0, 1, 5]),  # another seed set
      _seeded([1.1, 2.1, 3.3], seeds=[0, 1, 1]),  # a seed twice
      tuple(_row(v) for v in (1.1, 2.1, 3.3)),  # rows without seeds
  ):
    terms = [Term(1.0, other), Term(-1.0, av)]
    asked = intervals.contrast_interval(terms, "ade", pair_seeds=True)
    assert not asked.paired_seeds
    assert asked == intervals.contrast_interval(terms, "ade")
