"""The second edition of the criteria: "not measurable at this scale" and MDEs.

Edition 1 (the published verdicts) is checked by test_sweep_findings.py and
test_study_findings.py; here the rows are built so that edition 2 differs.
"""

import dataclasses
import math

import pytest

from avplan_jax.sweeps import findings
from avplan_jax.sweeps import measurability
from avplan_jax.sweeps import power
from avplan_jax.sweeps import run_groups
from avplan_jax.sweeps.findings import INCONCLUSIVE, NOT_MEASURABLE, REPRODUCED
from avplan_jax.workflows import sweep_report
from tests import sweep_rows

THREE = (-0.0625, 0.0, 0.0625)


def _scene_row(off_reference):
  """A row whose per-scene closed-loop stop counts are `off_reference`."""
  return {
      "metrics": {"off_reference": 0, "num_scenes": len(off_reference)},
      "per_scene": {"closed_loop": {"off_reference": list(off_reference)}},
  }


def test_the_rule_fires_above_half_of_the_scenes():
  six_of_ten = _scene_row([1] * 6 + [0] * 4)
  five_of_ten = _scene_row([1] * 5 + [0] * 5)
  assert measurability.off_reference_scenes(six_of_ten) == (6, 10)
  assert measurability.not_measurable_reason([six_of_ten]) == (
      "AV-grade: 6 of 10 scenes end off the reference (> 50 %)"
  )
  assert measurability.not_measurable_reason([five_of_ten]) is None  # not >
  # Pooled over seeds: 11 of 20.
  assert measurability.off_reference_share([six_of_ten, five_of_ten]) == (
      11,
      20,
  )
  assert measurability.not_measurable_reason([six_of_ten, five_of_ten])


def test_the_rule_reads_flat_counts_where_rows_have_no_per_scene_data():
  row = {"metrics": {"off_reference": 26, "num_scenes": 36}}
  assert measurability.off_reference_scenes(row) == (26, 36)
  assert measurability.not_measurable_reason([row]) is not None
  assert measurability.not_measurable_reason([{"metrics": {}}]) is None
  assert measurability.not_measurable_reason([]) is None


def _grid(off_reference):
  """Flat grid (ADE 1 m, collision rate 0.01 +- seed noise): every check
  holds 0; `off_reference` of each row's 10 scenes end off the reference."""
  rows = sweep_rows.grid_rows(
      lambda r, f: 1.0, seed_offsets=THREE, off_reference=off_reference
  )
  for row in rows:
    rate = 0.01 + 0.002 * (row["seed"] - 1)
    row["metrics"].update(collision_rate=rate, collisions=int(1000 * rate))
  return run_groups.group_by_setting(rows)


def test_edition_1_keeps_inconclusive_closed_loop_checks():
  finding = findings.range_finding(_grid(6))
  assert [c.verdict for c in finding.checks] == [INCONCLUSIVE] * 4
  assert finding.checks[2].reason == "interval holds 0"
  assert finding.verdict == INCONCLUSIVE


def test_edition_2_reads_not_measurable_when_av_grade_leaves_the_route():
  finding = findings.range_finding(_grid(6), findings.CRITERIA_EDITION)
  verdicts = [c.verdict for c in finding.checks]
  assert verdicts == [INCONCLUSIVE, INCONCLUSIVE] + [NOT_MEASURABLE] * 2
  assert finding.checks[2].reason == (
      "AV-grade: 18 of 30 scenes end off the reference (> 50 %)"
  )
  assert f"→ {NOT_MEASURABLE}" in finding.lines[-1]
  assert finding.verdict == INCONCLUSIVE  # the ADE checks are measurable


def test_edition_2_inconclusive_checks_carry_their_mde():
  finding = findings.range_finding(_grid(2), findings.CRITERIA_EDITION)
  assert [c.verdict for c in finding.checks] == [INCONCLUSIVE] * 4
  ade = finding.checks[0]
  mde = power.mde_from_half_width(ade.interval.half_width, 3)
  assert ade.reason == (
      f"interval holds 0; no effect larger than {findings.fmt(mde)} m"
  )
  assert "no effect larger than" in finding.checks[2].reason


def test_a_finding_of_only_unmeasurable_checks_is_not_measurable():
  assert findings.combine([NOT_MEASURABLE, NOT_MEASURABLE]) == NOT_MEASURABLE
  assert findings.combine([NOT_MEASURABLE, REPRODUCED]) == INCONCLUSIVE


def test_reproduced_checks_are_the_same_in_both_editions():
  rows = sweep_rows.grid_rows(
      lambda r, f: 2.0 if r == 20.0 else 1.0,
      seed_offsets=THREE,
      off_reference=6,
  )
  groups = run_groups.group_by_setting(rows)
  first = findings.all_findings(groups, findings.FIRST_EDITION)
  second = findings.all_findings(groups, findings.CRITERIA_EDITION)
  # Edition 2 adds its supplementary paired interval, and nothing else.
  assert all(c.paired is None for c in first[0].checks[:2])
  assert all(c.paired is not None for c in second[0].checks[:2])
  unpaired = [dataclasses.replace(c, paired=None) for c in second[0].checks]
  assert first[0].checks[:2] == unpaired[:2]
  assert first[0].checks[0].verdict == REPRODUCED


def test_an_unknown_edition_is_refused():
  with pytest.raises(ValueError, match="criteria edition 3"):
    findings.range_finding(_grid(2), 3)


def test_the_new_criteria_are_listed_for_the_reports():
  assert set(findings.EDITION_2_CRITERIA) == {
      "not_measurable",
      "mde",
      "combine",
  }
  assert "50 %" in findings.EDITION_2_CRITERIA["not_measurable"]
  assert math.isclose(measurability.MAX_OFF_REFERENCE_SHARE, 0.5)


# ---- Wired into the reports: rows name their edition. ----------------------


def _stamped(rows, edition):
  for row in rows:
    row[findings.ROW_EDITION_FIELD] = edition
  return rows


def _geometry_rows():
  """AV-grade, IoU 0.1 / 30° and 20 m / 360°, all ADE 1 m +- the seed
  offsets THREE (sample std 0.0625 per cell), no per-scene data: every check
  holds 0 and its interval is the t term over 3 seeds alone."""
  rows = []
  for name, noise in (
      ("av", {}),
      ("noisy", {"iou": 0.1, "rotation_deg": 30.0}),
      ("near", {"range_m": 20.0}),
  ):
    rows += [
        sweep_rows.row(name, seed, 1.0 + offset, **noise)
        for seed, offset in enumerate(THREE)
    ]
  return rows


def test_an_inconclusive_line_of_a_report_states_its_mde():
  # (a) R = ADE(near) - ADE(av) = 0: SE = sqrt(2 x 0.0625^2 / 3) = 0.05103;
  # MDE = (t_0.975,2 + t_0.8,2) SE = (4.3027 + 1.0607) x 0.05103 = 0.2737 m,
  # detected with 80 % power by the two-sided 95 % test.
  se = math.sqrt(2 * 0.0625**2 / 3)
  assert power.paired_mde(math.sqrt(2) * 0.0625, 3) == pytest.approx(
      (4.302653 + 1.060660) * se, rel=1e-6
  )
  rows = _stamped(_geometry_rows(), findings.CRITERIA_EDITION)
  text = sweep_report.render_report(rows, [], "/tmp/constructed")
  assert (
      "- (a) range effect R = ADE(20 m / 360°) - ADE(AV-grade) = 0 "
      "[-0.2196, 0.2196] (3 seeds, no per-scene data) → inconclusive "
      "(interval holds 0; no effect larger than 0.2737 m)"
      # Every seed's cells share their offset, so the paired differences
      # are all 0 and so is their spread.
      "; paired by seed (supplementary): 0 [0, 0] (3 seeds, no per-scene "
      "data), holds 0, no effect larger than 0 m"
  ) in text.splitlines()
  # Edition 1 (rows without the field) states no MDE.
  first = sweep_report.render_report(_geometry_rows(), [], "/tmp/constructed")
  assert "no effect larger than" not in first
  assert "paired by seed" not in first and "Supplementary" not in first
  assert "→ inconclusive (interval holds 0)" in first


def test_a_report_reads_not_measurable_when_av_grade_leaves_the_route():
  rows = [r for g in _grid(6).values() for r in g.rows]
  text = sweep_report.render_report(
      _stamped(rows, findings.CRITERIA_EDITION), [], "/tmp/grid"
  )
  lines = text.splitlines()
  reason = "AV-grade: 18 of 30 scenes end off the reference (> 50 %)"
  closed_loop = [
      line
      for line in lines
      if line.startswith("- collision rate [per scene step] (")
  ]
  assert len(closed_loop) == 6  # range (a), (b); FoV (a)-(d)
  for line in closed_loop:
    assert line.endswith(f"→ {NOT_MEASURABLE} ({reason})"), line
  assert (
      "- AV-grade model (1 h): 18 of 30 closed-loop scenes (60 %) end off the "
      "reference over 3 seed(s), more than 50 %: its closed-loop checks are "
      f'"{NOT_MEASURABLE}".'
  ) in lines
  # Each cell's closed-loop reach, pooled over its 3 seeds (800 simulated
  # steps each).
  assert any(
      line.startswith(
          "| rfull_f360 | AV-grade · 1 h | 3 | 120 | 1 | 15 | "
          "18 of 30 (60 %) | 2400 | "
      )
      for line in lines
  )
  # The ADE checks are measured: the findings stay inconclusive.
  assert "| 1 | Range | inconclusive |" in lines
  # At 5 of 10 scenes per seed the rule does not fire.
  measured = [r for g in _grid(5).values() for r in g.rows]
  text = sweep_report.render_report(
      _stamped(measured, findings.CRITERIA_EDITION), [], "/tmp/grid"
  )
  assert NOT_MEASURABLE + " (" not in text
  assert "at most 50 %: its closed-loop checks are judged." in text


def test_reports_say_which_criteria_are_new_in_the_edition():
  rows = [r for g in _grid(2).values() for r in g.rows]
  first = sweep_report.render_report(rows, [], "/tmp/grid")
  assert "scenes ending off the reference" not in first
  assert (
      "Fixed in `avplan_jax/sweeps/findings.py` before any result was seen; "
      "the same for every sweep and scale. Lower is better for every metric."
  ) in first.splitlines()
  assert "New in edition" not in first
  second = sweep_report.render_report(
      _stamped(rows, findings.CRITERIA_EDITION), [], "/tmp/grid"
  )
  assert "Fixed in `avplan_jax/sweeps/findings.py` before any" not in second
  assert '"fixed before any result was seen" does not hold for them' in second
  new = [
      line
      for line in second.splitlines()
      if line.startswith(f"- *New in edition {findings.CRITERIA_EDITION}:* ")
  ]
  assert len(new) == len(findings.EDITION_2_CRITERIA)
  # Edition 1's criteria come first, as they were.
  criteria = second.splitlines()
  assert criteria.index(f"- {findings.COMBINE_RULE}") < criteria.index(new[0])


def test_rows_name_the_edition_they_are_judged_by():
  assert findings.rows_edition([]) == findings.FIRST_EDITION
  assert findings.rows_edition([{}]) == findings.FIRST_EDITION
  assert findings.rows_edition([{}, {"criteria_edition": 2}]) == 2


def test_a_decided_closed_loop_check_is_not_measurable_either():
  # The rule is about what the rates measure, not about their interval: a
  # check whose interval excludes 0 says no more than one that holds it.
  av_rows = [_scene_row([1] * 6 + [0] * 4)]
  interval = findings.Interval(0.01, 0.005, 0.015, 3, events=40)
  decided = findings.Check("rate", interval, REPRODUCED, "", "collision_rate")
  judged = findings.second_edition(decided, av_rows)
  assert judged.verdict == NOT_MEASURABLE
  ade = findings.Check("ade", interval, REPRODUCED, "", "ade")
  assert findings.second_edition(ade, av_rows) == ade
  untested = findings.untested("rate", "missing grid cells")
  assert findings.second_edition(untested, av_rows) == untested


def test_the_paired_interval_is_shown_beside_the_verdict_not_in_it():
  # 20 m is worse than AV-grade by 0.05-0.15 m in each seed, while the
  # seeds' worlds move both cells by +-0.5 m: unpaired the check holds 0,
  # paired by seed it lies above 0; the verdict stays the unpaired one.
  rows = []
  for seed, (world, gap) in enumerate(
      zip((-0.5, 0.0, 0.5, -0.25, 0.25), (0.05, 0.10, 0.15, 0.10, 0.10))
  ):
    rows.append(sweep_rows.row("av", seed, 1.0 + world))
    rows.append(sweep_rows.row("near", seed, 1.0 + world + gap, range_m=20.0))
    rows.append(
        sweep_rows.row("noisy", seed, 1.0 + world, iou=0.1, rotation_deg=30.0)
    )
  groups = run_groups.group_by_setting(
      _stamped(rows, findings.CRITERIA_EDITION)
  )
  finding = findings.geometry_finding(groups, findings.CRITERIA_EDITION)
  range_effect = finding.checks[0]
  assert range_effect.verdict == INCONCLUSIVE
  assert range_effect.interval.low < 0 < range_effect.interval.high
  paired = range_effect.paired
  assert paired.paired_seeds and paired.seeds == 5
  assert paired.estimate == pytest.approx(0.10)
  # t(0.975, 4) x sd(0.05, 0.10, 0.15, 0.10, 0.10) / sqrt(5)
  assert paired.half_width == pytest.approx(
      2.776445 * 0.035355 / 5**0.5, rel=1e-4
  )
  assert paired.sign() == 1
  assert "paired by seed (supplementary): 0.1 [" in range_effect.line()
  assert "above 0" in range_effect.line()
