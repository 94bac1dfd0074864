"""The learning-curve report on constructed rows: table, rule, survival, files."""

import json
import math
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from avplan_jax.sweeps import survival
from avplan_jax.sweeps.survival import Stop
from avplan_jax.workflows import learning_curve_report as lcr
from tests import sweep_rows

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENES = 4
# Per scene (all cells): stop step and reason; steps 30 and 60 straddle 5 s.
STOP_STEPS = [30, 60, 200, 90]
STOP_REASONS = ["collision", "off_reference", "end", "off_reference"]


def _closed_loop_counts():
  return {
      "scene_index": list(range(SCENES)),
      "collisions": [int(r == "collision") for r in STOP_REASONS],
      "off_reference": [int(r == "off_reference") for r in STOP_REASONS],
      "simulated_steps": list(STOP_STEPS),
      "scene_steps": [200] * SCENES,
  }


def _row(setting, hours, steps, seed, ade, **metrics):
  cell = f"{setting}_{hours:g}h_{steps}steps"
  values = dict(
      train_steps=steps,
      train_seconds=0.5 * steps,
      train_hours=hours,
      num_scenes=SCENES,
      completed=1,
      passive_rear_collisions=1,
      collisions=1,
      off_reference=2,
  )
  values.update(metrics)
  row = sweep_rows.row(
      cell,
      seed,
      ade,
      hours=hours,
      scene_offsets=[-0.1, 0.0, 0.1, 0.0],
      **values,
  )
  row["config"]["train"]["max_steps"] = steps
  row["per_scene"]["closed_loop"] = _closed_loop_counts()
  return row


# AV-grade val ADE (seed mean) per hours and step budget:
#   0.25 h: 1200 is within 5 % of the best (4800) and 4800 = 4 x 1200 -> 1200;
#   1 h: 300 is 5.6 % above the best, 1200 within -> 1200;
#   2 h: still falling (1200 is 11 % above 4800) -> needs a longer budget.
AV_CURVES = {
    0.25: {300: 1.5, 1200: 1.02, 4800: 1.0},
    1.0: {300: 0.95, 1200: 0.92, 4800: 0.9},
    2.0: {300: 1.2, 1200: 0.95, 4800: 0.85},
}


def _rows():
  rows = [
      _row("av_grade", hours, steps, seed, ade + offset)
      for hours, curve in AV_CURVES.items()
      for steps, ade in curve.items()
      for seed, offset in enumerate((-0.01, 0.01))
  ]
  # 20 m / 70 deg: one seed of one cell, no passive-rear count in its rows.
  degraded = _row("range_20m_fov_70", 1.0, 1200, 0, 1.4, completed=0)
  del degraded["metrics"]["passive_rear_collisions"]
  return rows + [degraded]


def test_cells_are_grouped_by_setting_hours_and_budget():
  cells = lcr.cells_of(_rows())
  assert [(c.setting, c.hours, c.steps, len(c.rows)) for c in cells][:3] == [
      ("av_grade", 0.25, 300, 2),
      ("av_grade", 0.25, 1200, 2),
      ("av_grade", 0.25, 4800, 2),
  ]
  assert (cells[-1].setting, cells[-1].hours, cells[-1].steps) == (
      "range_20m_fov_70",
      1.0,
      1200,
  )
  assert len(cells) == 10


def test_the_rule_picks_budgets_and_the_largest_affordable_size():
  cells = lcr.cells_of(_rows())
  result = lcr.verdict(cells, budget_hours=1e6, planned_runs=1)
  assert result.budgets == {0.25: 1200, 1.0: 1200, 2.0: None}
  assert result.seconds_per_step == pytest.approx(0.5)
  # A run: 1200 steps x 0.5 s + one evaluation; 2 h has no budget, no cost.
  assert result.run_seconds[1.0] == pytest.approx(600 + result.eval_seconds)
  assert math.isnan(result.run_seconds[2.0])
  assert result.largest_size == 1.0
  # The rows' own time comes off the budget first: left with less than one
  # run's worth, nothing fits.
  tight = (result.spent_seconds + 10.0) / 3600.0
  assert lcr.verdict(cells, tight, 1).largest_size is None
  assert "none (no size with a chosen budget fits)" in "".join(
      lcr.verdict_lines(lcr.verdict(cells, tight, 1), {})
  )
  falling = lcr.cells_of(
      [r for r in _rows() if r["config"]["data"]["train_hours"] == 2.0]
  )
  assert "none (no size has a chosen budget yet)" in "".join(
      lcr.verdict_lines(lcr.verdict(falling, 1e6, 1), {})
  )
  # 3 runs of 1 h (or of 0.25 h: the same estimate) fit with 1 s to spare.
  exact = (result.spent_seconds + 3 * result.run_seconds[1.0] + 1.0) / 3600.0
  assert lcr.verdict(cells, exact, 3).largest_size == 1.0


def test_the_table_states_steps_epochs_ade_and_counts():
  rows = _rows()
  cells = lcr.cells_of(rows)
  summaries = [(c, lcr.summarise_cell(c, "/nonexistent")) for c in cells]
  av = lcr.table_markdown([p for p in summaries if p[0].setting == "av_grade"])
  lines = av.splitlines()
  assert lines[0] == lcr.TABLE_HEADER
  assert len(lines) == 2 + 9
  first = [field.strip() for field in lines[2].strip("|").split("|")]
  # No training log: 300 steps / floor(0.25 h x 36000 frames / stride 1 /
  # batch 64) = 300 / 140 steps per epoch (the base config's).
  assert first[:3] == ["0.25", "300", "≈2.14"]
  assert first[3].startswith("1.500 [")  # 2 seeds: an interval
  # completed 1, reached 1 + 1 passive rear; 5 s: the scene stopped at step
  # 30 failed; whole scene: 3 of 4 failed.
  assert first[4:12] == [
      "1 / 4",
      "2 / 4",
      "75 %",
      "25 %",
      "2 / 4",
      "1 / 4",
      "150",
      "2",
  ]
  ((_, degraded),) = [p for p in summaries if p[0].setting != "av_grade"]
  assert lcr.ade_text(degraded.ade) == "1.400 (1 seed)"
  assert degraded.reached == 0  # no passive-rear field: completed only


def test_epochs_are_measured_from_the_training_log(tmp_path):
  row = _row("av_grade", 0.25, 300, 0, 1.0)
  row["model_dir"] = "runs/train_x"
  os.makedirs(tmp_path / "runs" / "train_x")
  with open(tmp_path / "runs" / "train_x" / "metrics.jsonl", "w") as f:
    f.write(json.dumps({"phase": "train", "step": 50, "epoch": 0.5}) + "\n")
    f.write(json.dumps({"phase": "eval", "step": 100, "epoch": 1}) + "\n")
  assert lcr.steps_per_epoch(row, str(tmp_path)) == (100.0, True)
  (cell,) = lcr.cells_of([row])
  summary = lcr.summarise_cell(cell, str(tmp_path))
  assert summary.epochs == pytest.approx(3.0)
  assert summary.epochs_measured


def test_evaluation_seconds_are_measured_from_file_times(tmp_path):
  row = _row("av_grade", 0.25, 300, 0, 1.0)
  row["model_dir"] = "runs/train_x"
  folder = tmp_path / "runs" / "train_x"
  assert math.isnan(lcr.measured_evaluation_seconds(row, str(tmp_path)))
  for step, when in ((200, 1000.0), (300, 1100.0)):
    os.makedirs(folder / "checkpoints" / str(step))
    os.utime(folder / "checkpoints" / str(step), (when, when))
  os.makedirs(folder / "eval_k")
  (folder / "eval_k" / "done.json").write_text("{}")
  os.utime(folder / "eval_k" / "done.json", (1225.0, 1225.0))
  assert lcr.measured_evaluation_seconds(row, str(tmp_path)) == 125.0
  absolute = dict(row, model_dir=str(folder))
  seconds, basis = lcr.run_evaluation_seconds([absolute])
  assert (seconds, basis) == (125.0, "median measured over 1 run (file times)")
  # Without the folder: the cost model's estimate.
  seconds, basis = lcr.run_evaluation_seconds([dict(row, model_dir="no/such")])
  assert seconds == pytest.approx(lcr.evaluation_seconds(row))
  assert "cost.py" in basis
  # Two finished evaluations: which one is the row's is unknown.
  os.makedirs(folder / "eval_j")
  (folder / "eval_j" / "done.json").write_text("{}")
  assert math.isnan(lcr.measured_evaluation_seconds(row, str(tmp_path)))


def test_rows_of_several_workdirs_are_read_once_each(tmp_path):
  rows = _rows()
  for row in rows:
    row["model_dir"] = f"runs/{row['run']}"
  budget_300 = [r for r in rows if r["config"]["train"]["max_steps"] == 300]
  others = [r for r in rows if r["config"]["train"]["max_steps"] != 300]
  sweep_rows.write_rows(tmp_path / "a", budget_300)
  # The second workdir also holds one run of the first, made by one config.
  sweep_rows.write_rows(tmp_path / "b", others + budget_300[:1])
  read = lcr.read_sweeps([str(tmp_path / "a"), str(tmp_path / "b")])
  assert sorted(r["run"] for r in read) == sorted(r["run"] for r in rows)
  first = next(r for r in read if r["run"] == budget_300[0]["run"])
  assert first["model_dir"] == os.path.join(
      str(tmp_path / "a"), budget_300[0]["model_dir"]
  )
  clash = dict(budget_300[0], config_hash="other")
  sweep_rows.write_rows(tmp_path / "c", [clash])
  with pytest.raises(ValueError, match="different configs"):
    lcr.read_sweeps([str(tmp_path / "a"), str(tmp_path / "c")])
  with pytest.raises(FileNotFoundError, match="no such sweep workdir"):
    lcr.read_sweeps([str(tmp_path / "a"), str(tmp_path / "typo")])


def test_survival_curve_of_constructed_stops():
  stops = [Stop(s, r) for s, r in zip(STOP_STEPS, STOP_REASONS)]
  curve = survival.survival_curve(stops, num_steps=201)
  assert curve.scenes == 4
  assert curve.times_s[50] == pytest.approx(5.0)
  assert curve.driving[0] == 1.0
  assert curve.driving[29] == 1.0 and curve.driving[30] == 0.75
  assert curve.stopped["collision"][30] == 0.25
  assert curve.driving[60] == 0.5 and curve.stopped["off_reference"][60] == 0.25
  assert curve.stopped["off_reference"][90] == 0.5
  assert curve.driving[199] == 0.25 and curve.driving[200] == 0.0
  assert curve.stopped["end"][200] == 0.25
  total = curve.driving + sum(curve.stopped.values())
  np.testing.assert_allclose(total, 1.0)
  assert survival.not_failed_share(stops) == 0.75  # step 30 = 3 s failed
  assert survival.not_failed_share(stops, horizon_s=6.0) == 0.5
  assert survival.not_failed_share(stops, horizon_s=None) == 0.25
  assert math.isnan(survival.not_failed_share([]))


def test_row_stops_read_counts_or_reasons_and_degrade_without_data():
  row = _row("av_grade", 1.0, 300, 0, 1.0)
  assert survival.row_stops(row) == [
      Stop(s, r) for s, r in zip(STOP_STEPS, STOP_REASONS)
  ]
  assert survival.scene_length([row]) == 200
  # A collision flagged passive rear is a stop the planner could not prevent.
  row["per_scene"]["closed_loop"]["passive_rear"] = [1, 0, 0, 0]
  passive = survival.row_stops(row)
  assert [s.reason for s in passive] == ["passive_rear"] + STOP_REASONS[1:]
  assert survival.not_failed_share(passive, None) == 0.5
  row["per_scene"]["closed_loop"]["passive_rear"] = [0] * SCENES
  row["per_scene"]["closed_loop"]["stop_reason"] = ["end"] * SCENES
  assert [s.reason for s in survival.row_stops(row)] == ["end"] * SCENES
  del row["per_scene"]["closed_loop"]
  assert survival.row_stops(row) is None
  assert survival.scene_length([row]) is None
  with pytest.raises(ValueError, match="unknown stop reasons"):
    survival.survival_curve([Stop(3, "parked")])


def test_write_report_writes_tables_verdict_and_figures(tmp_path):
  rows = _rows()
  # A cell without per-scene closed-loop data still gets its table line.
  rows[-1]["per_scene"] = None
  sweep_rows.write_rows(tmp_path / "sweep", rows)
  out = tmp_path / "report"
  text = lcr.write_report(str(tmp_path / "sweep"), str(out), 1e6, 1)
  assert "## av_grade" in text and "## range_20m_fov_70" in text
  assert "- 0.25 h: 1200 steps" in text
  assert "- 2 h: needs a longer budget" in text
  assert "Largest affordable size: **1 h at 1200 steps**" in text
  # 1 h at 1200 steps: 1 completed + 1 passive rear of 4 = 50 %.
  assert "50 %, met" in text
  assert (out / "learning_curve.md").read_text() == text
  payload = json.loads((out / "learning_curve.json").read_text())
  assert payload["verdict"]["budgets"] == {"0.25": 1200, "1": 1200, "2": None}
  for name in (
      "ade_vs_steps.png",
      "ade_vs_hours.png",
      "closed_loop_vs_steps.png",
      "closed_loop_vs_hours.png",
      "survival_av_grade.png",
      "survival_range_20m_fov_70.png",
  ):
    assert (out / "figures" / name).stat().st_size > 0, name


def test_a_finetuned_row_gets_the_check_table_not_a_curve_cell(tmp_path):
  rows = _rows()
  finetuned = sweep_rows.row(
      "range_20m_fov_70_1h_1200steps_ft",
      0,
      1.2,
      finetune=True,
      before=(1.4, 0.01),
      train_steps=74,
  )
  sweep_rows.write_rows(tmp_path / "sweep", rows + [finetuned])
  text = lcr.write_report(str(tmp_path / "sweep"), str(tmp_path / "out"))
  assert "## Fine-tuning check" in text
  assert "| range_20m_fov_70_1h_1200steps_ft | 0 | 74 |" in text
  assert "1.400 → 1.200 | -0.200 |" in text
  payload = json.loads((tmp_path / "out" / "learning_curve.json").read_text())
  assert [c["ade_after"] for c in payload["finetune_checks"]] == [1.2]
  # The curves stay of base models: the 20 m / 70 deg cell has its one row.
  assert len(lcr.cells_of(rows + [finetuned])) == len(lcr.cells_of(rows))


def test_write_report_without_rows_fails(tmp_path):
  with pytest.raises(FileNotFoundError, match="no result rows"):
    lcr.write_report(str(tmp_path))


def test_command_prints_the_report(tmp_path):
  rows = _rows()
  sweep_rows.write_rows(tmp_path / "steps_300", rows[:2])
  sweep_rows.write_rows(tmp_path / "others", rows[2:])
  out = tmp_path / "report"
  done = subprocess.run(
      [
          sys.executable,
          "-m",
          "experiments.learning_curve",
          f"--workdir={tmp_path / 'steps_300'},{tmp_path / 'others'}",
          f"--out={out}",
          "--budget_hours=1e6",
          "--planned_runs=1",
      ],
      capture_output=True,
      text=True,
      cwd=REPO_ROOT,
      timeout=240,
  )
  assert done.returncode == 0, done.stdout + done.stderr
  assert "Largest affordable size: **1 h at 1200 steps**" in done.stdout
  assert done.stdout.strip() == (out / "learning_curve.md").read_text().strip()
