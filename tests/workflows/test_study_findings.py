"""The study's findings page: each finding read from its own sweep's rows."""

import math
import os

from avplan_jax.sweeps import findings
from avplan_jax.sweeps import results
from avplan_jax.sweeps import run_groups
from avplan_jax.workflows import study
from avplan_jax.workflows import study_findings
from configs.sweeps import study_plan
from tests import sweep_rows

THREE = (-0.0625, 0.0, 0.0625)  # per-seed ADE offsets


def _grid(ade_of_range):
  """The 4 x 4 grid, 3 seeds; collision rates twice as high where ADE is."""
  low = min(ade_of_range.values())
  return sweep_rows.grid_rows(
      lambda r, f: ade_of_range[r],
      lambda r, f: 0.0625 if ade_of_range[r] > low else 0.03125,
      seed_offsets=THREE,
  )


def test_findings_are_read_from_their_own_sweeps(tmp_path):
  grid = _grid({20.0: 2.0, 40.0: 1.0, 60.0: 1.0, math.inf: 1.0})
  sweep_rows.write_rows(tmp_path / "quality_grid", grid)
  # A contradicting grid in another sweep's folder must not reach the range
  # finding: each finding has one source.
  reversed_grid = _grid({20.0: 1.0, 40.0: 2.0, 60.0: 2.0, math.inf: 2.0})
  sweep_rows.write_rows(tmp_path / "geometric", reversed_grid)
  read = study_findings.read_findings(str(tmp_path))
  assert [f.key for f, _, _ in read] == [
      "range",
      "fov",
      "geometry",
      "finetune",
      "quantity",
      "influence",
  ]
  by_key = {f.key: (f, sweep, rows) for f, sweep, rows in read}
  own = findings.range_finding(run_groups.group_by_setting(grid))
  assert by_key["range"][0].verdict == own.verdict == findings.REPRODUCED
  assert by_key["range"][0].lines == own.lines
  assert by_key["range"][1:] == ("quality_grid", len(grid))
  assert by_key["quantity"][0].verdict is None  # no rows in its folder
  assert by_key["quantity"][1:] == ("quantity_quality", 0)


def test_the_page_says_what_is_missing_and_when_nothing_is(tmp_path):
  grid = _grid({20.0: 2.0, 40.0: 1.0, 60.0: 1.0, math.inf: 1.0})
  sweep_rows.write_rows(tmp_path / "quality_grid", grid)
  planned = {
      "quality_grid": len(grid) + 6,
      "geometric": 3,
      "quantity_quality": 0,
      "influence": 0,
  }
  path = study_findings.write_findings(str(tmp_path), planned)
  text = open(path, encoding="utf-8").read()
  assert path == str(tmp_path / "FINDINGS.md")
  assert (
      f"**Provisional: {len(grid)} of {len(grid) + 9} runs of the plan are "
      "published** (missing: quality_grid 6, geometric 3)"
  ) in text
  assert (
      "| 1 | Range | " + findings.CLAIMS["range"][1] + " | reproduced | "
      f"[quality_grid](quality_grid/report.md), {len(grid)} rows |"
  ) in text
  assert "| 5 | Quantity vs quality |" in text and "not testable" in text
  assert "## 1. Range: reproduced" in text
  # A planned sweep the page does not read (the second edition's
  # data_scaling) is not counted as a missing run of the findings.
  study_findings.write_findings(str(tmp_path), {**planned, "data_scaling": 60})
  assert (
      f"**Provisional: {len(grid)} of {len(grid) + 9} runs of the plan are "
      "published** (missing: quality_grid 6, geometric 3)"
  ) in open(path, encoding="utf-8").read()
  complete = {**planned, "quality_grid": len(grid), "geometric": 0}
  study_findings.write_findings(str(tmp_path), complete)
  text = open(path, encoding="utf-8").read()
  assert "Provisional" not in text
  assert "Every run of the study's plan has its row." in text


def test_no_rows_no_page_and_other_plans_write_none(tmp_path):
  assert study_findings.write_findings(str(tmp_path)) is None
  sweep_rows.write_rows(
      tmp_path / "quality_grid",
      _grid({20.0: 2.0, 40.0: 1.0, 60.0: 1.0, math.inf: 1.0}),
  )
  mix = study_plan.PLANS["sensor_mix"]("quickstart")
  assert study.write_findings_page(str(tmp_path), mix) is None
  assert not (tmp_path / "FINDINGS.md").exists()
  page = study.write_findings_page(
      str(tmp_path), study_plan.parts("quickstart")
  )
  assert page == str(tmp_path / "FINDINGS.md")
  assert "runs of the plan are published" in open(page).read()


REPOSITORY = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)


def test_a_published_cell_reads_one_interval_on_every_page():
  # Issue 31: the fine-tuning table gave 20 m / 70° (23 collisions) the
  # interval [0, 0.00185] and AV-grade another interval than its sweep's
  # summary. A cell's number now has its summary's interval everywhere.
  results_root = os.path.join(REPOSITORY, "results")
  read = dict(
      (f.key, f) for f, _, _ in study_findings.read_findings(results_root)
  )
  summary = {
      entry["cell"]: entry
      for entry in results.summarise(
          results.read_rows(os.path.join(results_root, "quality_grid"))
      )
  }

  def shown(cell):
    entry = summary[cell]
    return (
        f"{findings.fmt(entry['collision_rate_mean'])} "
        f"[{findings.fmt(entry['collision_rate_low'])}, "
        f"{findings.fmt(entry['collision_rate_high'])}]"
    )

  line = next(
      line
      for line in read["finetune"].table.splitlines()
      if line.startswith("| 20 m / 70° |") and "collision rate" in line
  )
  before, _, reference = line.strip(" |").split(" | ")[3:]
  assert before.startswith(shown("range_20m_fov_70") + " (3 seeds, 23 events)")
  assert shown("range_20m_fov_70") == "0.0008622 [0.0005466, 0.001294]"
  assert reference.startswith(shown("range_full_fov_360"))
  assert "[0, " not in read["finetune"].table


def test_a_second_edition_page_names_its_new_criteria(tmp_path):
  # A flat grid (every check holds 0), its rows made by an edition-2 sweep.
  grid = _grid({20.0: 1.0, 40.0: 1.0, 60.0: 1.0, math.inf: 1.0})
  sweep_rows.write_rows(tmp_path / "first" / "quality_grid", grid)
  first = open(study_findings.write_findings(str(tmp_path / "first"))).read()
  for row in grid:
    row[findings.ROW_EDITION_FIELD] = findings.CRITERIA_EDITION
  sweep_rows.write_rows(tmp_path / "second" / "quality_grid", grid)
  second = open(study_findings.write_findings(str(tmp_path / "second"))).read()
  assert "Criteria edition" not in first and "no effect larger" not in first
  assert findings.criteria_note(findings.CRITERIA_EDITION) in second
  for text in findings.EDITION_2_CRITERIA.values():
    assert text in second
  # Its inconclusive checks state what they could have detected.
  assert "→ inconclusive (interval holds 0; no effect larger than" in second
  assert (
      "The 48 rows of these sweeps hold 48 distinct trained models.\n" in second
  )


def test_the_page_says_its_rows_are_first_edition_only_while_they_are(
    tmp_path,
):
  grid = _grid({20.0: 1.0, 40.0: 1.0, 60.0: 1.0, math.inf: 1.0})
  sweep_rows.write_rows(tmp_path / "second" / "quality_grid", grid)
  for row in grid:
    row.pop("edition", None)  # made before rows named their edition
  sweep_rows.write_rows(tmp_path / "first" / "quality_grid", grid)
  first = open(study_findings.write_findings(str(tmp_path / "first"))).read()
  second = open(study_findings.write_findings(str(tmp_path / "second"))).read()
  assert study_findings.FIRST_EDITION_NOTE in first
  assert study_findings.FIRST_EDITION_NOTE not in second
