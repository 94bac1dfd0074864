"""Findings of the study checked on hand-made rows with known verdicts.

Rows without per-scene data have seed-only intervals (Student t), so the
intervals below follow from the seed offsets alone; the per-scene tests build
the scene sums explicitly.
"""

import math

import numpy as np
import pytest

from avplan_jax.sweeps import findings
from avplan_jax.sweeps import intervals
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps.findings import CONTRADICTED, INCONCLUSIVE, REPRODUCED
from tests import sweep_rows

NAN = math.nan
THREE = (-0.0625, 0.0, 0.0625)  # seed offsets: std 0.0625


def _groups(rows):
  return run_groups.group_by_setting(rows)


def _verdicts(finding):
  return [c.verdict for c in finding.checks]


def test_combine_rule():
  assert findings.combine([REPRODUCED, REPRODUCED]) == REPRODUCED
  assert findings.combine([REPRODUCED, None]) == INCONCLUSIVE  # untested lowers
  assert findings.combine([REPRODUCED, CONTRADICTED, None]) == CONTRADICTED
  assert findings.combine([REPRODUCED, INCONCLUSIVE]) == INCONCLUSIVE
  assert findings.combine([None, None]) is None and findings.combine([]) is None


def test_judge_reads_the_interval_sign_and_its_preconditions():
  def iv(low, high, seeds=3, events=-1):
    return intervals.Interval((low + high) / 2, low, high, seeds, events=events)

  assert findings.judge(iv(0.1, 0.5)) == (REPRODUCED, "")
  assert findings.judge(iv(-0.5, -0.1)) == (CONTRADICTED, "")
  assert findings.judge(iv(-0.1, 0.5)) == (INCONCLUSIVE, "interval holds 0")
  assert findings.judge(iv(0.1, 0.5, seeds=1))[0] == INCONCLUSIVE
  assert findings.judge(intervals.NO_VALUE) == (None, "no value")
  # A rate check over cells with few events is inconclusive whatever its sign.
  rows = (
      sweep_rows.row("a", 0, 1.0, 0.004),
      sweep_rows.row("a", 1, 1.0, 0.004),
  )
  terms = [intervals.Term(1.0, rows)]
  assert findings.judge(iv(0.1, 0.5), "collision_rate", terms) == (
      INCONCLUSIVE,
      "8 events, needs 10",
  )
  assert findings.judge(iv(0.1, 0.5), "ade", terms) == (REPRODUCED, "")


def test_formatting():
  assert findings.fmt(0.03125) == "0.03125"
  assert findings.fmt(-0.0) == "0" and findings.fmt(NAN) == "n/a"
  iv = intervals.Interval(2.0, 1.5, 2.5, 3, scenes=40, seed_noise=True)
  assert findings.fmt_interval(iv) == "2 [1.5, 2.5] (3 seeds)"
  assert findings.fmt_interval(
      intervals.Interval(2.0, math.nan, math.nan, 1)
  ) == ("2 (1 seed, no interval)")
  assert findings.fmt_interval(iv._replace(scenes=0)) == (
      "2 [1.5, 2.5] (3 seeds, no per-scene data)"
  )
  assert findings.fmt_interval(iv._replace(events=7)) == (
      "2 [1.5, 2.5] (3 seeds, 7 events)"
  )
  assert findings.fmt_interval(intervals.NO_VALUE) == "n/a"


# ---- Range ----------------------------------------------------------------------


def _range_rows(ade, collision_rate=lambda r, f: NAN, offsets=THREE):
  return sweep_rows.grid_rows(ade, collision_rate, seed_offsets=offsets)


def test_range_reproduced_when_only_20m_is_worse():
  rows = _range_rows(
      lambda r, f: 2.0 if r == 20.0 else 1.0,
      lambda r, f: 0.0625 if r == 20.0 else 0.03125,
  )
  finding = findings.range_finding(_groups(rows))
  assert finding.verdict == REPRODUCED
  assert _verdicts(finding) == [REPRODUCED] * 4
  # 16 independent cells of 3 seeds (std 0.0625): the gain's seed term is
  # t(2) * 0.0625 * sqrt(8 / 16 / 3).
  half = 4.302653 * 0.0625 * math.sqrt(8 / 16 / 3)
  gain = finding.checks[0]
  np.testing.assert_allclose(
      (gain.interval.low, gain.interval.high), (1 - half, 1 + half), rtol=1e-6
  )
  assert finding.lines[3].startswith(
      "ADE [m] (a) gain 20→40 m = 1 [0.8902, 1.11] "
      "(3 seeds, no per-scene data) → reproduced"
  )


def test_range_reversed_is_contradicted():
  ade = {20.0: 1.0, 40.0: 2.0, 60.0: 2.0, math.inf: 2.0}
  finding = findings.range_finding(_groups(_range_rows(lambda r, f: ade[r])))
  assert finding.verdict == CONTRADICTED
  assert finding.checks[0].verdict == CONTRADICTED
  # Collision rates are n/a everywhere: their checks are untested, never dropped.
  assert [c.verdict for c in finding.checks[2:]] == [None, None]
  assert finding.lines[-1] == (
      "collision rate [per scene step] (b) 20→40 m gain vs beyond "
      "40 m: untested (missing grid cells)"
  )


def test_range_with_a_closed_loop_left_out_is_inconclusive():
  finding = findings.range_finding(
      _groups(_range_rows(lambda r, f: 2.0 if r == 20.0 else 1.0))
  )
  assert _verdicts(finding) == [REPRODUCED, REPRODUCED, None, None]
  assert finding.verdict == INCONCLUSIVE


def test_range_flat_with_seed_noise_is_inconclusive():
  finding = findings.range_finding(_groups(_range_rows(lambda r, f: 1.0)))
  assert finding.checks[0].verdict == INCONCLUSIVE
  assert finding.checks[0].reason == "interval holds 0"


def test_single_seed_is_never_more_than_inconclusive():
  rows = _range_rows(
      lambda r, f: 2.0 if r == 20.0 else 1.0,
      lambda r, f: 0.0625 if r == 20.0 else 0.03125,
      offsets=(0.0,),
  )
  finding = findings.range_finding(_groups(rows))
  assert finding.verdict == INCONCLUSIVE
  assert _verdicts(finding) == [INCONCLUSIVE] * 4
  assert finding.checks[0].line() == (
      "ADE [m] (a) gain 20→40 m = 1 (1 seed, no interval) → inconclusive (1 seed: "
      "training noise unmeasured, needs 2)"
  )


def test_range_gains_beyond_40m_contradict_the_small_gains_part():
  ade = {20.0: 2.0, 40.0: 1.5, 60.0: 1.0, math.inf: 0.5}
  finding = findings.range_finding(_groups(_range_rows(lambda r, f: ade[r])))
  assert _verdicts(finding)[:2] == [REPRODUCED, CONTRADICTED]
  assert finding.verdict == CONTRADICTED


def test_range_uses_60m_as_far_without_full_range_and_needs_three_ranges():
  rows = [
      r
      for r in _range_rows(lambda r, f: 2.0 if r == 20.0 else 1.0)
      if not r["cell"].startswith("rfull")
  ]
  finding = findings.range_finding(_groups(rows))
  assert "gain 40 m→60 m" in finding.checks[1].name
  quick = [
      sweep_rows.row(n, s, 1.0, range_m=r, fov_deg=f)
      for n, r, f in (
          ("a", math.inf, 360.0),
          ("b", 20.0, 360.0),
          ("c", math.inf, 70.0),
          ("d", 20.0, 70.0),
      )
      for s in (0, 1)
  ]
  finding = findings.range_finding(_groups(quick))
  assert finding.verdict is None
  assert finding.lines[1].startswith(
      "ADE [m]: no values at 20 m, 40 m and 60 m"
  )


def test_paired_scene_bootstrap_sees_a_small_effect_through_scene_noise():
  # Scenes differ by +-1 m, the 20 m models are 0.05 m worse on every scene and
  # seeds agree to 1 mm: paired over scenes the gain is clear.
  scenes = np.tile([-1.0, 1.0], 20)
  rows = []
  for range_m in sweep_rows.RANGES:
    for fov in sweep_rows.FOVS:
      for seed, offset in enumerate((-0.001, 0.0, 0.001)):
        ade = (1.05 if range_m == 20.0 else 1.0) + offset
        rows.append(
            sweep_rows.row(
                f"r{range_m:g}_f{fov:g}",
                seed,
                ade,
                NAN,
                range_m=range_m,
                fov_deg=fov,
                scene_offsets=scenes,
            )
        )
  finding = findings.range_finding(_groups(rows))
  gain = finding.checks[0]
  assert gain.verdict == REPRODUCED and gain.interval.scenes == 40
  np.testing.assert_allclose(gain.interval.estimate, 0.05, atol=1e-12)
  assert gain.interval.half_width < 0.01
  # Each cell alone carries the scene noise: its interval is wide.
  cell = intervals.metric_interval(rows[:3], "ade")
  assert cell.half_width > 0.2


# ---- Field of view ------------------------------------------------------------------


def test_fov_reproduced_with_diminishing_gains_and_value_behind():
  ade = {70.0: 3.0, 130.0: 2.0, 270.0: 1.5, 360.0: 1.25}
  collisions = {70.0: 0.25, 130.0: 0.125, 270.0: 0.0625, 360.0: 0.03125}
  rows = _range_rows(lambda r, f: ade[f], lambda r, f: collisions[f])
  finding = findings.fov_finding(_groups(rows))
  assert finding.verdict == REPRODUCED
  assert [c.interval.estimate for c in finding.checks[:4]] == [
      1.0,
      0.5,
      0.75,
      0.25,
  ]


def test_fov_without_value_behind_is_inconclusive_and_reversed_is_contradicted():
  ade = {70.0: 3.0, 130.0: 2.0, 270.0: 1.5, 360.0: 1.5}
  finding = findings.fov_finding(_groups(_range_rows(lambda r, f: ade[f])))
  assert _verdicts(finding)[:4] == [
      REPRODUCED,
      REPRODUCED,
      REPRODUCED,
      INCONCLUSIVE,
  ]
  ade = {70.0: 1.0, 130.0: 2.0, 270.0: 2.0, 360.0: 2.0}
  assert findings.fov_finding(
      _groups(_range_rows(lambda r, f: ade[f]))
  ).verdict == (CONTRADICTED)


# ---- Geometric noise ------------------------------------------------------------------


def _geometry_rows(noisy_ade, with_range=True):
  rows = []
  for seed, offset in enumerate(THREE):
    rows += [
        sweep_rows.row("av", seed, 1.0 + offset),
        sweep_rows.row(
            "noisy", seed, noisy_ade + offset, iou=0.1, rotation_deg=30.0
        ),
        sweep_rows.row("mid", seed, 1.03125 + offset, iou=0.5),
    ]
    if with_range:
      rows.append(sweep_rows.row("r20", seed, 3.0 + offset, range_m=20.0))
  return rows


def test_geometry_negligible_next_to_range_is_reproduced():
  finding = findings.geometry_finding(_groups(_geometry_rows(1.0625)))
  assert finding.verdict == REPRODUCED
  assert [c.interval.estimate for c in finding.checks] == [2.0, 0.4375, 0.5625]
  assert finding.lines[3] == (
      "Noisiest (IoU 0.1 / rot 30°): ΔADE = 0.0625 m = "
      "6.25 cm (study: ~1 cm)."
  )


def test_geometry_as_bad_as_range_is_contradicted():
  assert findings.geometry_finding(_groups(_geometry_rows(2.5))).verdict == (
      CONTRADICTED
  )


def test_geometry_without_a_range_cell_is_not_testable():
  finding = findings.geometry_finding(
      _groups(_geometry_rows(1.0625, with_range=False))
  )
  assert finding.verdict is None
  assert any(
      line.startswith("No 20 m / 360° cell at 1 h") for line in finding.lines
  )


# ---- Fine-tuning ----------------------------------------------------------------------


def _finetune_rows(after_ade, before_ade=2.0):
  rows = []
  for seed, offset in enumerate(THREE):
    rows += [
        sweep_rows.row(
            "av_ft",
            seed,
            0.875 + offset,
            NAN,
            finetune=True,
            before=(1.0 + offset, NAN),
        ),
        sweep_rows.row(
            "d_ft",
            seed,
            after_ade + offset,
            NAN,
            range_m=20.0,
            fov_deg=70.0,
            finetune=True,
            before=(before_ade + offset, NAN),
        ),
    ]
  return rows


def test_finetune_closing_most_of_the_gap_reproduces_on_ade():
  # The AV-grade reference is the AV-grade fine-tuned cell's model before fine-tuning.
  finding = findings.finetune_finding(_groups(_finetune_rows(1.25)))
  assert _verdicts(finding) == [REPRODUCED, REPRODUCED, None, None]
  assert finding.verdict == INCONCLUSIVE  # collision rate untested
  assert [c.interval.estimate for c in finding.checks[:2]] == [1.0, 0.25]
  assert finding.table.splitlines()[2].startswith(
      "| 20 m / 70° | 1 | ADE [m] | 2 ["
  )


def test_finetune_not_closing_the_gap_is_contradicted():
  finding = findings.finetune_finding(_groups(_finetune_rows(2.5)))
  assert _verdicts(finding)[:2] == [REPRODUCED, CONTRADICTED]
  assert finding.verdict == CONTRADICTED


def test_finetune_uses_the_plain_cell_when_before_metrics_are_missing():
  rows = []
  for seed, offset in enumerate(THREE):
    rows += [
        sweep_rows.row("av", seed, 1.0 + offset, NAN),
        sweep_rows.row("d", seed, 2.0 + offset, NAN, range_m=40.0),
        sweep_rows.row(
            "d_ft", seed, 1.75 + offset, NAN, range_m=40.0, finetune=True
        ),
    ]
  finding = findings.finetune_finding(_groups(rows))
  assert finding.checks[0].interval.estimate == 1.0
  assert finding.checks[1].interval.estimate == -0.25  # 0.5 * 1 - 0.75
  assert finding.checks[1].verdict == CONTRADICTED


def test_finetune_not_testable_without_degraded_finetuned_cells():
  finding = findings.finetune_finding(_groups([sweep_rows.row("av", 0, 1.0)]))
  assert (finding.verdict, finding.lines) == (
      None,
      ["no degraded cell with fine-tuning"],
  )


# ---- Quantity vs quality ---------------------------------------------------------------


def _quantity_rows(
    degraded_ade,
    finetuned_ade,
    with_10x_av=True,
    offsets=(-0.015625, 0.0, 0.015625),
):
  # Names say nothing: the cells are found by their configs.
  rows = []
  for seed, offset in enumerate(offsets):
    rows += [
        sweep_rows.row("alpha", seed, 1.5 + offset, NAN, hours=1.0),
        sweep_rows.row(
            "gamma",
            seed,
            degraded_ade + offset,
            NAN,
            hours=10.0,
            range_m=40.0,
            fov_deg=270.0,
        ),
        sweep_rows.row(
            "delta",
            seed,
            finetuned_ade + offset,
            NAN,
            hours=10.0,
            range_m=40.0,
            fov_deg=270.0,
            finetune=True,
            before=(degraded_ade + offset, NAN),
        ),
    ]
    if with_10x_av:
      rows.append(sweep_rows.row("beta", seed, 1.0 + offset, NAN, hours=10.0))
  return rows


def test_quantity_beats_and_approaches_on_ade():
  finding = findings.quantity_finding(_groups(_quantity_rows(1.25, 1.125)))
  ade_checks = [c for c in finding.checks if c.name.startswith("ADE")]
  assert [c.verdict for c in ade_checks] == [REPRODUCED] * 3
  assert [c.interval.estimate for c in ade_checks] == [0.25, 0.5, 0.125]
  assert finding.verdict == INCONCLUSIVE  # collision rates are n/a: untested
  # The same means with 4x the seed noise: the approach check holds 0.
  noisy = findings.quantity_finding(
      _groups(_quantity_rows(1.25, 1.125, offsets=THREE))
  )
  assert noisy.checks[2].verdict == INCONCLUSIVE


def test_quantity_worse_than_1x_is_contradicted():
  finding = findings.quantity_finding(_groups(_quantity_rows(1.75, 1.5)))
  assert finding.checks[0].verdict == CONTRADICTED
  assert finding.verdict == CONTRADICTED


def test_quantity_without_10x_av_grade_leaves_the_approach_untested():
  finding = findings.quantity_finding(
      _groups(_quantity_rows(1.25, 1.125, with_10x_av=False))
  )
  assert _verdicts(finding)[:2] == [REPRODUCED, None]
  assert finding.checks[1].reason == "no 10x AV-grade cell"
  assert finding.verdict == INCONCLUSIVE


# ---- Influence ----------------------------------------------------------------------


def test_bin_selections():
  distance_edges = [10.0 * i for i in range(11)]
  bearing_edges = [-180.0 + 30.0 * i for i in range(12)]
  np.testing.assert_array_equal(
      np.flatnonzero(findings.distance_bins_within(distance_edges, 40.0)),
      [0, 1, 2, 3],
  )
  np.testing.assert_array_equal(
      np.flatnonzero(findings.distance_bins_beyond(distance_edges, 20.0)),
      range(2, 11),
  )
  np.testing.assert_array_equal(
      np.flatnonzero(findings.bearing_bins_outside(bearing_edges, 270.0)),
      [0, 11],
  )
  np.testing.assert_array_equal(
      np.flatnonzero(findings.bearing_bins_outside(bearing_edges, 130.0)),
      [0, 1, 2, 9, 10, 11],
  )


# Counts large enough that Wilson / Newcombe intervals exclude their thresholds.
AV_DISTANCE = (
    [100] * 11,
    [30, 30, 20, 10, 5] + [0] * 6,
    [10, 10, 10, 10] + [0] * 7,
)
AV_BEARING = ([100] * 12, [20] + [5] * 10 + [20], [0] * 12)
SECTOR = ([400, 400, 400], [90, 20, 15], [10, 5, 5])
NEAR_ONLY = ([100] * 11, [30, 30] + [0] * 9, [10, 10] + [0] * 9)
NONE_BEHIND = ([100] * 12, [0] + [5] * 10 + [0], [0] * 12)


def _seeded(triple, seed):
  """A count triple with `seed` more very influential agents in the first bin:
  seeds that differ a little, as trainings do."""
  agents, very, slightly = (list(t) for t in triple)
  very[0] += seed
  return agents, very, slightly


def _influence_rows(
    with_models=True, range_model_distance=NEAR_ONLY, seeds=(0, 1, 2)
):
  rows = [
      sweep_rows.row(
          "av",
          seed,
          1.0,
          influence=sweep_rows.influence(
              _seeded(AV_DISTANCE, seed), AV_BEARING, SECTOR
          ),
      )
      for seed in seeds
  ]
  if with_models:
    for seed in seeds:
      rows += [
          sweep_rows.row(
              "r20",
              seed,
              1.0,
              range_m=20.0,
              influence=sweep_rows.influence(
                  _seeded(range_model_distance, seed), AV_BEARING, SECTOR
              ),
          ),
          sweep_rows.row(
              "f270",
              seed,
              1.0,
              fov_deg=270.0,
              influence=sweep_rows.influence(
                  _seeded(AV_DISTANCE, seed), NONE_BEHIND, SECTOR
              ),
          ),
      ]
  return rows


def test_influence_reproduced():
  finding = findings.influence_finding(_groups(_influence_rows()))
  assert finding.verdict == REPRODUCED
  assert _verdicts(finding) == [REPRODUCED] * 6
  assert finding.lines[0] == (
      "AV-grade model (1 h, 3 run(s)): 3300 agents observed, "
      "408 influential (very 288, slightly 120)."
  )
  # Check (a), by hand: seeds have 130, 131, 132 of 135, 136, 137 influential
  # agents within 40 m. Wilson interval of the pooled 393 / 408, widened in
  # quadrature by t(0.975, 2) * std(per-seed shares) / sqrt(3).
  near = finding.checks[0]
  shares = np.array([130 / 135, 131 / 136, 132 / 137])
  low, high = intervals.wilson_interval(393, 408)
  seed_part = 4.302653 * shares.std(ddof=1) / math.sqrt(3)
  share = 393 / 408
  np.testing.assert_allclose(
      (near.interval.low, near.interval.high),
      (
          share - math.hypot(share - low, seed_part) - 0.5,
          share + math.hypot(high - share, seed_part) - 0.5,
      ),
      rtol=1e-6,
  )
  assert near.interval.seed_noise and near.interval.seeds == 3


def test_influence_of_one_seed_is_inconclusive():
  # Counts this large give a pooled interval far from 0, but one training says
  # nothing about another: the checks need MIN_SEEDS seeds, like every other.
  finding = findings.influence_finding(_groups(_influence_rows(seeds=(0,))))
  assert _verdicts(finding) == [INCONCLUSIVE] * 6
  assert "1 seed: training noise unmeasured" in finding.checks[0].reason


def test_influence_seed_spread_widens_a_count_interval():
  # The 20 m model's share beyond 20 m is higher than AV-grade's for every
  # seed's pooled counts, but its seeds disagree widely: inconclusive.
  def spread(seed):
    agents, very, slightly = (list(t) for t in AV_DISTANCE)
    very[5] = (0, 40, 80)[seed]  # 40-50 m: 0, 40 or 80 of 100 agents
    return agents, very, slightly

  rows = [
      sweep_rows.row(
          "av",
          seed,
          1.0,
          influence=sweep_rows.influence(AV_DISTANCE, AV_BEARING, SECTOR),
      )
      for seed in range(3)
  ] + [
      sweep_rows.row(
          "r20",
          seed,
          1.0,
          range_m=20.0,
          influence=sweep_rows.influence(spread(seed), AV_BEARING, SECTOR),
      )
      for seed in range(3)
  ]
  check = findings.influence_finding(_groups(rows)).checks[4]
  assert "beyond 20 m" in check.name
  # Beyond 20 m, per seed of 900 agents: AV-grade 55 influential; the 20 m
  # model 55, 95, 135.
  pooled = intervals.proportion_difference_interval(165, 2700, 285, 2700)
  assert pooled.high < 0  # counts alone: "contradicted"
  assert check.interval.estimate == pytest.approx(pooled.estimate)
  assert check.verdict == INCONCLUSIVE
  assert check.interval.low < pooled.low and check.interval.high > 0


def test_influence_with_an_unchanged_range_model_is_inconclusive():
  finding = findings.influence_finding(
      _groups(_influence_rows(range_model_distance=AV_DISTANCE))
  )
  range_check = finding.checks[4]
  assert (
      "beyond 20 m" in range_check.name and range_check.verdict == INCONCLUSIVE
  )
  assert range_check.interval.estimate == 0.0
  assert finding.verdict == INCONCLUSIVE


def test_influence_of_the_av_grade_model_alone_is_inconclusive():
  finding = findings.influence_finding(
      _groups(_influence_rows(with_models=False))
  )
  assert _verdicts(finding) == [REPRODUCED] * 4 + [None, None]
  assert finding.verdict == INCONCLUSIVE
  assert finding.lines[-1] == (
      "fov-limited model vs AV-grade: untested (no "
      "fov-limited model with influence metrics)"
  )
  none = findings.influence_finding(_groups([sweep_rows.row("av", 0, 1.0)]))
  assert none.verdict is None


def test_criteria_constants_are_the_documented_ones():
  # The criteria are fixed in code: a change here is a change of the study's rules.
  assert (findings.MIN_SEEDS, findings.MIN_RATE_EVENTS) == (2, 10)
  assert (
      findings.RANGE_FAR_FACTOR,
      findings.FINETUNE_CLOSED_FRACTION,
      findings.GEOMETRY_NEGLIGIBLE_FRACTION,
      findings.QUANTITY_APPROACH_FRACTION,
  ) == (2.0, 0.5, 0.25, 0.5)
  assert intervals.LEVEL == pytest.approx(0.95)
