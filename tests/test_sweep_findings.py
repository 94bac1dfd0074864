"""Findings of the study checked on hand-made rows with known outcomes.

Values are exact binary fractions (0.25, 0.0625, ...), so every difference and
every printed number below is exact.
"""

import math

import numpy as np

from avplan_jax.sweeps import findings
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps.findings import INCONCLUSIVE, NOT_REPRODUCED, PARTLY, REPRODUCED
from tests import sweep_rows

NAN = math.nan
FOV_MEANS = "mean over FoV 70°, 130°, 270°, 360°"
RANGE_MEANS = "mean over range 20 m, 40 m, 60 m, full"


def _groups(rows):
  return run_groups.group_by_setting(rows)


def test_combine_rule():
  assert findings.combine([REPRODUCED, REPRODUCED]) == REPRODUCED
  assert findings.combine([REPRODUCED, None]) == REPRODUCED
  assert findings.combine([REPRODUCED, NOT_REPRODUCED]) == PARTLY
  assert findings.combine([PARTLY, NOT_REPRODUCED]) == PARTLY
  assert findings.combine([INCONCLUSIVE, INCONCLUSIVE]) == INCONCLUSIVE
  assert findings.combine([INCONCLUSIVE, NOT_REPRODUCED]) == NOT_REPRODUCED
  assert findings.combine([None, None]) is None


def test_beats_against_spread():
  assert findings.beats(0.5, 0.25) == REPRODUCED
  assert findings.beats(0.125, 0.25) == INCONCLUSIVE
  assert findings.beats(-0.5, 0.25) == NOT_REPRODUCED
  assert findings.beats(0.0, 0.0) == NOT_REPRODUCED


def test_formatting():
  assert findings.fmt(0.03125) == "0.03125"
  assert findings.fmt(1.0 / 3.0) == "0.3333"
  assert findings.fmt(-0.0) == "0"
  assert findings.fmt(NAN) == "n/a" and findings.fmt(None) == "n/a"
  assert findings.fmt_stat(run_groups.Stat(2.0, 0.25, 2)) == "2 ± 0.25 (n=2)"
  assert findings.fmt_stat(run_groups.Stat(NAN, NAN, 0)) == "n/a"


# ---- Range ----------------------------------------------------------------------

def test_range_reproduced_when_only_20m_is_worse():
  rows = sweep_rows.grid_rows(lambda r, f: 2.0 if r == 20.0 else 1.0,
                              lambda r, f: 0.0625 if r == 20.0 else 0.03125,
                              seed_offsets=(-0.25, 0.25))
  finding = findings.range_finding(_groups(rows))
  assert finding.verdict == REPRODUCED
  assert finding.lines == [
      "Grid cells at 1 training hours, no fine-tuning.",
      f"ADE [m], {FOV_MEANS} (seeds per cell: 2): 20 m 2, 40 m 1, 60 m 1, full 1. "
      "Gain 20→40 m = 1; largest change beyond 40 m = 0; seed spread = 0.25 → "
      "reproduced.",
      f"collision rate [per scene step], {FOV_MEANS} (seeds per cell: 2): 20 m 0.0625, "
      "40 m 0.03125, 60 m 0.03125, full 0.03125. Gain 20→40 m = 0.03125; largest "
      "change beyond 40 m = 0; seed spread = 0 → reproduced."]


def test_range_flat_with_seed_noise_is_inconclusive_and_nan_skipped():
  rows = sweep_rows.grid_rows(lambda r, f: 1.0, lambda r, f: NAN,
                              seed_offsets=(-0.25, 0.25))
  finding = findings.range_finding(_groups(rows))
  assert finding.verdict == INCONCLUSIVE
  assert finding.lines[1].endswith(
      "Gain 20→40 m = 0; largest change beyond 40 m = 0; seed spread = 0.25 → "
      f"{INCONCLUSIVE}.")
  assert finding.lines[2] == (
      "collision rate [per scene step]: n/a (no values at 20 m, 40 m and 60 m or full "
      "for a shared FoV)")


def test_range_flat_without_noise_is_not_reproduced():
  rows = sweep_rows.grid_rows(lambda r, f: 1.0, lambda r, f: 0.0)
  assert findings.range_finding(_groups(rows)).verdict == NOT_REPRODUCED


def test_range_with_gains_beyond_40m_is_partly():
  ade = {20.0: 2.0, 40.0: 1.5, 60.0: 1.0, math.inf: 1.0}
  rows = sweep_rows.grid_rows(lambda r, f: ade[r], lambda r, f: NAN)
  finding = findings.range_finding(_groups(rows))
  assert finding.verdict == PARTLY
  assert "Gain 20→40 m = 0.5; largest change beyond 40 m = 0.5; seed spread = 0" in (
      finding.lines[1])


def test_range_averages_over_shared_fovs_and_uses_longer_ranges_present_everywhere():
  ade = {20.0: 2.0, 40.0: 1.0, 60.0: 5.0, math.inf: 1.0}
  rows = [r for r in sweep_rows.grid_rows(lambda r, f: ade[r] + f / 1024,
                                          lambda r, f: NAN)
          if not (r["cell"].startswith("r60_") and r["cell"] != "r60_f360")]
  line = findings.range_finding(_groups(rows)).lines[1]
  # 60 m is only at 360 deg, so it is left out; FoV offsets average to 207.5 / 1024.
  assert line.startswith(f"ADE [m], {FOV_MEANS} (seeds per cell: 1): 20 m 2.203, "
                         "40 m 1.203, full 1.203.")


def test_range_not_testable_on_a_quickstart_grid():
  rows = [sweep_rows.row(n, 0, 1.0, range_m=r, fov_deg=f)
          for n, r, f in (("a", math.inf, 360.0), ("b", 20.0, 360.0),
                          ("c", math.inf, 70.0), ("d", 20.0, 70.0))]
  finding = findings.range_finding(_groups(rows))
  assert finding.verdict is None
  assert finding.lines[1].startswith("ADE [m]: n/a")
  no_grid = findings.range_finding(_groups([sweep_rows.row("g", 0, 1.0, iou=0.5)]))
  assert no_grid.lines == ["no range × FoV grid cells in these rows"]


# ---- Field of view ------------------------------------------------------------------

def test_fov_reproduced_with_diminishing_gains_and_value_behind():
  ade = {70.0: 3.0, 130.0: 2.0, 270.0: 1.5, 360.0: 1.25}
  collisions = {70.0: 0.25, 130.0: 0.125, 270.0: 0.0625, 360.0: 0.03125}
  rows = sweep_rows.grid_rows(lambda r, f: ade[f], lambda r, f: collisions[f])
  finding = findings.fov_finding(_groups(rows))
  assert finding.verdict == REPRODUCED
  assert finding.lines[1] == (
      f"ADE [m], {RANGE_MEANS} (seeds per cell: 1): 70° 3, 130° 2, 270° 1.5, "
      "360° 1.25. Gain 70→130° = 1; 130→270° = 0.5; 270→360° (behind) = 0.25; "
      "seed spread = 0 → reproduced.")


def test_fov_without_value_behind_is_partly():
  ade = {70.0: 3.0, 130.0: 2.0, 270.0: 1.5, 360.0: 1.5}
  rows = sweep_rows.grid_rows(lambda r, f: ade[f], lambda r, f: NAN)
  finding = findings.fov_finding(_groups(rows))
  assert finding.verdict == PARTLY
  assert "270→360° (behind) = 0; seed spread = 0 → partly." in finding.lines[1]


# ---- Geometric noise ------------------------------------------------------------------

def _geometry_rows(noisy_ade, with_range=True):
  rows = [sweep_rows.row("av", 0, 1.0),
          sweep_rows.row("noisy", 0, noisy_ade, iou=0.1, rotation_deg=30.0),
          sweep_rows.row("mid", 0, 1.03125, iou=0.5)]
  if with_range:
    rows.append(sweep_rows.row("r20", 0, 1.5, range_m=20.0))
  return rows


def test_geometry_negligible_next_to_range_is_reproduced():
  finding = findings.geometry_finding(_groups(_geometry_rows(1.0625)))
  assert finding.verdict == REPRODUCED
  assert finding.lines == [
      "AV-grade (1 h): ADE 1 ± 0 (n=1).",
      "IoU 0.1 / rot 30°: ADE 1.062 ± 0 (n=1) (Δ vs AV-grade 0.0625)",
      "IoU 0.5: ADE 1.031 ± 0 (n=1) (Δ vs AV-grade 0.03125)",
      "Noisiest (IoU 0.1 / rot 30°): |ΔADE| = 0.0625 m = 6.25 cm (study: ~1 cm).",
      "Range effect ADE(20 m / 360°) - ADE(AV-grade) = 0.5 (20 m: 1.5 ± 0 (n=1)); "
      "geo / range effect = 0.125; seed spread = 0 → reproduced."]


def test_geometry_as_bad_as_range_is_not_reproduced():
  assert findings.geometry_finding(_groups(_geometry_rows(1.75))).verdict == (
      NOT_REPRODUCED)
  assert findings.geometry_finding(_groups(_geometry_rows(1.25))).verdict == PARTLY


def test_geometry_without_a_range_cell_is_not_testable():
  finding = findings.geometry_finding(_groups(_geometry_rows(1.0625, with_range=False)))
  assert finding.verdict is None
  assert finding.lines[-1].startswith("No 20 m / 360° cell at 1 h to compare with")


# ---- Fine-tuning ----------------------------------------------------------------------

def _finetune_rows(after_ade, before_seeds=(2.0,)):
  rows = [sweep_rows.row("av_ft", 0, 0.875, NAN, finetune=True, before=(1.0, NAN))]
  rows += [sweep_rows.row("d_ft", seed, after_ade, NAN, range_m=20.0, fov_deg=70.0,
                          finetune=True, before=(before, NAN))
           for seed, before in enumerate(before_seeds)]
  return rows


def test_finetune_closing_most_of_the_gap_is_reproduced():
  # The AV-grade reference is the AV-grade fine-tuned cell's model before fine-tuning.
  finding = findings.finetune_finding(_groups(_finetune_rows(1.25)))
  assert finding.verdict == REPRODUCED
  assert finding.lines == [
      "ADE [m]: mean gap to AV-grade over 1 setting(s) 1 before FT → 0.25 after "
      "(ratio 0.25); seed spread = 0 → reproduced.",
      "collision rate [per scene step]: n/a"]
  assert finding.table.splitlines()[2] == (
      "| 20 m / 70° | 1 | ADE [m] | 2 ± 0 (n=1) | 1.25 ± 0 (n=1) | 1 ± 0 (n=1) | "
      "1 → 0.25 |")


def test_finetune_partial_and_noisy_gaps():
  assert findings.finetune_finding(_groups(_finetune_rows(1.75))).verdict == PARTLY
  assert findings.finetune_finding(_groups(_finetune_rows(2.5))).verdict == (
      NOT_REPRODUCED)
  noisy = findings.finetune_finding(_groups(_finetune_rows(1.25, (0.5, 3.5))))
  assert noisy.verdict == INCONCLUSIVE
  assert "seed spread = 1.5" in noisy.lines[0]


def test_finetune_uses_the_plain_cell_when_before_metrics_are_missing():
  rows = [sweep_rows.row("av", 0, 1.0, NAN),
          sweep_rows.row("d", 0, 2.0, NAN, range_m=40.0),
          sweep_rows.row("d_ft", 0, 1.75, NAN, range_m=40.0, finetune=True)]
  finding = findings.finetune_finding(_groups(rows))
  assert finding.verdict == PARTLY
  assert finding.lines[0].startswith("ADE [m]: mean gap to AV-grade over 1 setting(s) "
                                     "1 before FT → 0.75 after")


def test_finetune_not_testable_without_degraded_finetuned_cells():
  finding = findings.finetune_finding(_groups([sweep_rows.row("av", 0, 1.0)]))
  assert (finding.verdict, finding.lines) == (None, ["no degraded cell with fine-tuning"])


# ---- Quantity vs quality ---------------------------------------------------------------

def _quantity_rows(degraded_ade, finetuned_ade):
  # Names say nothing: the cells are found by their configs.
  return [sweep_rows.row("alpha", 0, 1.5, NAN, hours=1.0),
          sweep_rows.row("beta", 0, 1.0, NAN, hours=10.0),
          sweep_rows.row("gamma", 0, degraded_ade, NAN, hours=10.0, range_m=40.0,
                         fov_deg=270.0),
          sweep_rows.row("delta", 0, finetuned_ade, NAN, hours=10.0, range_m=40.0,
                         fov_deg=270.0, finetune=True, before=(degraded_ade, NAN))]


def test_quantity_beats_and_approaches_is_reproduced():
  finding = findings.quantity_finding(_groups(_quantity_rows(1.25, 1.125)))
  assert finding.verdict == REPRODUCED
  assert finding.lines == [
      "ADE [m]: AV-grade 1x (1 h) 1.5 ± 0 (n=1); AV-grade 10x 1 ± 0 (n=1)",
      "ADE [m], 40 m / 270° 10x 1.25 ± 0 (n=1): beats 1x AV-grade by 0.25 (spread 0) "
      "→ reproduced",
      "ADE [m], 40 m / 270° 10x + FT 1.125 ± 0 (n=1): gap to 10x AV-grade 0.125 vs "
      "1x→10x AV-grade gain 0.5 (spread 0) → reproduced",
      "ADE [m]: reproduced.",
      "collision rate [per scene step]: n/a"]


def test_quantity_worse_than_1x_is_not_reproduced():
  finding = findings.quantity_finding(_groups(_quantity_rows(1.75, 1.5)))
  assert finding.verdict == NOT_REPRODUCED
  assert "beats 1x AV-grade by -0.25 (spread 0) → not reproduced" in finding.lines[1]
  assert "gap to 10x AV-grade 0.5 vs 1x→10x AV-grade gain 0.5" in finding.lines[2]
  assert findings.quantity_finding(_groups(_quantity_rows(1.25, 1.5))).verdict == PARTLY


# ---- Influence ----------------------------------------------------------------------

def test_bin_selections():
  distance_edges = [10.0 * i for i in range(11)]
  bearing_edges = [-180.0 + 30.0 * i for i in range(12)]
  np.testing.assert_array_equal(
      np.flatnonzero(findings.distance_bins_within(distance_edges, 40.0)), [0, 1, 2, 3])
  np.testing.assert_array_equal(
      np.flatnonzero(findings.distance_bins_beyond(distance_edges, 20.0)), range(2, 11))
  np.testing.assert_array_equal(
      np.flatnonzero(findings.bearing_bins_outside(bearing_edges, 270.0)), [0, 11])
  np.testing.assert_array_equal(
      np.flatnonzero(findings.bearing_bins_outside(bearing_edges, 130.0)),
      [0, 1, 2, 9, 10, 11])


AV_DISTANCE = ([10] * 11, [3, 3, 2, 1] + [0] * 7, [1, 1, 1, 1] + [0] * 7)
AV_BEARING = ([10] * 12, [1] + [0] * 10 + [1], [0] * 12)
SECTOR = ([40, 40, 40], [6, 2, 1], [1, 1, 1])
NEAR_ONLY = ([10] * 11, [3, 3] + [0] * 9, [1, 1] + [0] * 9)
NONE_BEHIND = ([10] * 12, [0] * 12, [0] * 12)


def _influence_rows(with_models=True, range_model_distance=NEAR_ONLY):
  rows = [sweep_rows.row("av", 0, 1.0, influence=sweep_rows.influence(
      AV_DISTANCE, AV_BEARING, SECTOR))]
  if with_models:
    rows += [sweep_rows.row("r20", 0, 1.0, range_m=20.0, influence=sweep_rows.influence(
                 range_model_distance, AV_BEARING, SECTOR)),
             sweep_rows.row("f270", 0, 1.0, fov_deg=270.0, influence=sweep_rows.influence(
                 AV_DISTANCE, NONE_BEHIND, SECTOR))]
  return rows


def test_influence_reproduced():
  finding = findings.influence_finding(_groups(_influence_rows()))
  assert finding.verdict == REPRODUCED
  assert finding.lines == [
      "AV-grade model (1 h, 1 run(s)): 110 agents observed, 13 influential (very 9, "
      "slightly 4).",
      "Share within 40 m = 1 (> 0.5?) → reproduced",
      "Sector shares front / side / back = 0.5833 / 0.25 / 0.1667; front largest → "
      "reproduced; back >= 0.05 → reproduced",
      "20 m / 360° model: proportion of influential agents beyond 20 m 0 vs AV-grade "
      "0.05556 (spread 0) → reproduced",
      "full / 270° model: proportion of influential agents outside 270° 0 vs AV-grade "
      "0.1 (spread 0) → reproduced"]


def test_influence_with_an_unchanged_range_model_is_partly():
  finding = findings.influence_finding(_groups(_influence_rows(
      range_model_distance=AV_DISTANCE)))
  assert finding.verdict == PARTLY
  assert finding.lines[3].endswith("beyond 20 m 0.05556 vs AV-grade 0.05556 (spread 0) "
                                   "→ not reproduced")


def test_influence_of_the_av_grade_model_alone_is_at_most_partly():
  finding = findings.influence_finding(_groups(_influence_rows(with_models=False)))
  assert finding.verdict == PARTLY
  assert finding.lines[-1] == (
      "Not tested: no range-limited model with influence metrics; no fov-limited "
      "model with influence metrics.")
  none = findings.influence_finding(_groups([sweep_rows.row("av", 0, 1.0)]))
  assert none.verdict is None
