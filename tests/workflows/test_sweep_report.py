"""The markdown findings report of a sweep workdir, checked line by line."""

import math
import os

import pytest

from avplan_jax.sweeps import findings
from avplan_jax.sweeps import run_groups
from avplan_jax.workflows import study_findings
from avplan_jax.workflows import sweep_report as report
from tests import sweep_rows

NAN = math.nan


def grid_and_noise_rows():
  """A grid where only 20 m is worse (3 seeds, offsets 0, +-0.0625) and FoV is
  flat, plus one geometric-noise cell (1 seed)."""
  rows = sweep_rows.grid_rows(
      lambda r, f: 2.0 if r == 20.0 else 1.0,
      lambda r, f: 0.0625 if r == 20.0 else 0.03125,
      seed_offsets=(-0.0625, 0.0, 0.0625),
  )
  return rows + [
      sweep_rows.row("noisy", 0, 1.0625, 0.03125, iou=0.1, rotation_deg=30.0)
  ]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
  workdir = tmp_path_factory.mktemp("grid")
  sweep_rows.write_rows(workdir, grid_and_noise_rows())
  path = report.write_report(str(workdir))
  with open(path) as f:
    return workdir, path, f.read()


def test_report_written_to_workdir(written):
  workdir, path, text = written
  assert path == str(workdir / "report.md")
  assert text.startswith(f"# Sweep report: {workdir.name}\n")


def test_verdicts_and_numbers(written):
  _, _, text = written
  lines = text.splitlines()
  assert "| 1 | Range | reproduced |" in lines
  # FoV: flat (intervals hold 0); geometry: the noisy cell has 1 seed.
  assert "| 2 | Field of view | inconclusive |" in lines
  assert "| 3 | Geometric noise | inconclusive |" in lines
  assert "### 1. Range: reproduced" in lines
  assert (
      "- ADE [m] (a) gain 20→40 m = 1 [0.8902, 1.11] (3 seeds, no per-scene "
      "data) → reproduced"
  ) in lines
  assert (
      "- ADE [m] (a) gain 70→130° = 0 [-0.1098, 0.1098] (3 seeds, no per-scene "
      "data) → inconclusive (interval holds 0)"
  ) in lines
  assert (
      "- (b) 0.25 R - geo = 0.1875 (1 seed, no interval) → inconclusive (1 seed: "
      "training noise unmeasured, needs 2)"
  ) in lines


def test_precision_of_the_evaluation(written):
  _, _, text = written
  lines = text.splitlines()
  assert (
      "- AV-grade model (1 h): ADE 1 [0.8447, 1.155] (3 seeds, no per-scene "
      "data), half-width 0.1553 m (compare with the effects below)."
  ) in lines
  assert (
      "- AV-grade model: 93 collisions in 3000 steps over 3 seed(s); collision "
      "rate 0.031 [0.02502, 0.03798] (3 seeds, 93 events)."
  ) in lines


def test_untestable_findings_are_listed_with_reasons(written):
  _, _, text = written
  lines = text.splitlines()
  assert "## Not testable with these rows" in lines
  assert "- 4. Fine-tuning: no degraded cell with fine-tuning" in lines
  assert (
      "- 5. Quantity vs quality: no AV-grade cell with a degraded cell at ten "
      "times its hours"
  ) in lines
  assert (
      "- 6. Agent influence: no AV-grade cell with influence metrics" in lines
  )


def test_criteria_and_scale_are_printed(written):
  _, _, text = written
  lines = text.splitlines()
  for criterion in findings.CRITERIA.values():
    assert criterion in text
  assert f"- {findings.COMBINE_RULE}" in lines
  assert "- Runs: 49 in 17 cells; sweeps: test." in lines
  assert "- Training: 15 epochs, batch 64, 120 steps and 30 s per run." in lines
  assert (
      "- Model: resnet50 (width 64, float32); raster 224×224 px at 0.5 m/px."
      in lines
  )
  assert (
      "- Validation (AV-grade input): 0.05 h; open loop 400 samples; closed loop "
      "10 scenes, 1000 scene steps (800 simulated), 5 km per run."
  ) in lines
  assert any(
      line.startswith(
          "- Seeds per cell: 1, 3. Intervals are 95 %: a paired "
          "bootstrap over validation scenes"
      )
      for line in lines
  )
  assert "single seed" not in text


def test_every_cell_in_the_summary_and_grid_tables(written):
  _, _, text = written
  lines = text.splitlines()
  summary = lines[lines.index("## All cells") + 4 :]
  cells = [
      line.split(" | ")[0].lstrip("| ")
      for line in summary
      if line.startswith("| ")
  ]
  assert len(cells) == 17 and "noisy" in cells
  assert (
      # SGD steps, data hours and epochs (the config's: no step cap), then
      # the metrics.
      "| r20_f70 | 20 m / 70° · 1 h | 3 | 120 | 1 | 15 | 2 [1.845, 2.155] "
      "(3 seeds, no "
      "per-scene data) | 4 [3.689, 4.311] (3 seeds, no per-scene data) | 0.062 "
      "[0.05341, 0.07158] (3 seeds, 186 events) | 0.002 [0.000734, 0.004353] "
      "(3 seeds, 6 events) |"
  ) in lines
  assert (
      "| noisy | IoU 0.1 / rot 30° · 1 h | 1 | 120 | 1 | 15 | 1.062 (1 seed, "
      "no interval) | "
      "2.125 (1 seed, no interval) | 0.031 [0.02106, 0.044] (1 seed, 31 events) "
      "| 0.002 [0.0002422, 0.007225] (1 seed, 2 events) |"
  ) in lines
  assert (
      "| 20 m | "
      + " | ".join(["2 [1.845, 2.155] (3 seeds, no per-scene data)"] * 4)
      + " |"
  ) in lines


def test_figures_embedded_with_relative_links(written):
  workdir, _, text = written
  for name in (
      "grid_collision_rate.png",
      "grid_ade.png",
      "geometric_noise.png",
      "step_error.png",
  ):
    assert f"](figures/{name})" in text
    assert os.path.getsize(workdir / "figures" / name) > 0
  assert "quantity_bars.png" not in text


def test_single_seed_caveat_and_na_metrics():
  rows = [sweep_rows.row("only", 0, 1.0, NAN)]
  text = report.render_report(rows, [], "/tmp/somewhere")
  assert "Every cell has a single seed: training noise is unmeasured" in text
  assert (
      "| only | AV-grade · 1 h | 1 | 120 | 1 | 15 | 1 (1 seed, no interval) | "
      "2 (1 seed, no "
      "interval) | n/a | 0.002 [0.0002422, 0.007225] (1 seed, 2 events) |"
  ) in text
  assert "± 0" not in text
  assert "## Figures" not in text


def test_empty_workdir_is_an_error(tmp_path):
  with pytest.raises(ValueError, match=r"no result rows in .*results"):
    report.write_report(str(tmp_path))


def _trained(cell, seed, model_dir, **kwargs):
  row = sweep_rows.row(cell, seed, 1.0, **kwargs)
  row["model_dir"] = model_dir
  return row


def test_each_cell_states_its_steps_hours_and_epochs():
  plain = _trained("av", 0, "/old/machine/runs/train_a")  # 120 steps, 1 h
  # A first-edition fine-tuned row: its own steps are the fine-tuning's, its
  # base steps are those of the row of its base model.
  tuned = _trained("av_ft", 0, "runs/train_a/finetune_b", finetune=True)
  tuned["metrics"].update(train_steps=20, finetune_hours=0.1)
  # A second-edition row measures both phases and its epochs (a step cap).
  capped = _trained("capped", 0, "runs/train_c", hours=2.0)
  capped["config"]["train"]["max_steps"] = 300
  capped["metrics"].update(train_steps=300, base_train_steps=300)
  uncounted = _trained("capped_old", 0, "runs/train_d", hours=2.0)
  uncounted["config"]["train"]["max_steps"] = 300
  rows = [plain, tuned, capped, uncounted]
  assert report.cell_budget([plain], rows) == ("120", "1", "15")
  assert report.cell_budget([tuned], rows) == (
      "120 + 20 FT",
      "1 + 0.1 FT",
      "15 + 2 FT",
  )
  capped["metrics"]["train_epochs"] = 12.5
  assert report.cell_budget([capped], rows) == ("300", "1", "12.5")
  # The scale section, too, states the epochs trained, not the config's 15.
  (training,) = [
      line
      for line in report.scale_lines([capped])
      if line.startswith("Training:")
  ]
  assert training.startswith("Training: 12.5 epochs, batch 64,"), training
  # Capped without a measured epoch count: the config's epochs were not all
  # trained, so the report does not claim them.
  assert report.cell_budget([uncounted], rows)[2] == "?"
  table = report.summary_table(rows)
  assert (
      "| av_ft | AV-grade · 1 h + FT | 1 | 120 + 20 FT | 1 + 0.1 FT |" in table
  )


def test_reports_count_distinct_models_not_rows():
  rows = [
      _trained("av", 0, "/machine/grid/runs/train_a"),
      _trained("av_ft", 0, "/machine/grid/runs/train_a/finetune_b"),
      # The same model re-evaluated by another sweep (influence), and a row
      # copied from another sweep: no new model.
      _trained("av_influence", 0, "runs/train_a"),
      dict(_trained("iou_1", 0, "runs/train_a"), copied_from="grid/av__seed0"),
      _trained("near", 0, "runs/train_e", range_m=20.0),
  ]
  assert run_groups.distinct_models(rows) == (3, 1, 2)
  assert run_groups.model_key(rows[1]) == "train_a/finetune_b"
  assert report.models_line(rows) == (
      "Distinct models among these rows: 3 of 5; 1 rows copied from another "
      "sweep (`copied_from`), whose models were trained there; 2 rows "
      "evaluate a model another row here evaluates."
  )


def test_the_published_study_rows_hold_138_models():
  # Issue 31: 156 rows, 138 models (grid rows copied into the geometric and
  # quantity sweeps, the influence sweep re-evaluating grid models).
  root = os.path.join(
      os.path.dirname(os.path.dirname(os.path.dirname(__file__))), "results"
  )
  assert study_findings.models_line(root).startswith(
      "The 156 rows of these sweeps hold 138 distinct trained models: 18 rows "
      "evaluate a model another row evaluates (9 of them copied"
  )


def test_the_models_sentence_says_why_rows_share_models():
  assert study_findings.models_sentence(35, 35, 0, 0) == (
      "The 35 rows of these sweeps hold 35 distinct trained models."
  )
  assert study_findings.models_sentence(45, 40, 5, 5) == (
      "The 45 rows of these sweeps hold 40 distinct trained models: 5 rows "
      "evaluate a model another row evaluates (all copied from another "
      "sweep), and are no new models."
  )
  assert "(each re-evaluating another sweep's model)" in (
      study_findings.models_sentence(20, 17, 0, 3)
  )
  assert "(9 of them copied from another sweep, the rest re-evaluating" in (
      study_findings.models_sentence(156, 138, 9, 18)
  )


def _quantity_rows(equal_steps=True):
  offsets = [-0.1, 0.0, 0.1]
  rows = []
  for seed, noise in enumerate((-0.01, 0.01)):
    rows.append(
        sweep_rows.row("av_grade_1x", seed, 1.5 + noise, scene_offsets=offsets)
    )
    rows.append(
        sweep_rows.row(
            "av_grade_10x",
            seed,
            1.0 + noise,
            hours=10.0,
            scene_offsets=offsets,
            train_steps=1200,
        )
    )
    rows.append(
        sweep_rows.row(
            "cut_10x",
            seed,
            1.2 + noise,
            hours=10.0,
            range_m=20.0,
            scene_offsets=offsets,
            train_steps=1200,
        )
    )
    if equal_steps:
      for cell, ade, range_m in (
          ("av_grade_10x_equal_steps", 1.4, math.inf),
          ("cut_10x_equal_steps", 1.45, 20.0),
      ):
        row = sweep_rows.row(
            cell,
            seed,
            ade + noise,
            hours=10.0,
            range_m=range_m,
            scene_offsets=offsets,
            train_steps=120,
        )
        row["config"]["train"]["max_steps"] = 120
        rows.append(row)
  return rows


def test_the_quantity_sweeps_two_protocols_side_by_side():
  rows = _quantity_rows()
  lines = report.quantity_protocols_lines(
      run_groups.group_by_setting(rows), rows
  )
  text = "\n".join(lines)
  assert lines[0] == "## Quantity vs quality, both protocols"
  assert "AV-grade 1x (AV-grade · 1 h: 120 steps, 1 h, 15 epochs)" in text
  table = [
      l for l in lines if l.startswith("| AV-grade") or l.startswith("| 20")
  ]
  assert [l.split(" | ")[1] for l in table] == [
      "paper (10x steps)",
      "paper (10x steps)",
      "equal steps",
      "equal steps",
  ]
  # The equal-steps AV-grade cell: 120 steps, ΔADE = 1.4 - 1.5 = -0.1 m.
  assert table[2].startswith(
      "| AV-grade · 10 h · 120 steps | equal steps | 120 |"
  )
  assert "| -0.1 [" in table[2]
  assert "| -0.5 [" in table[0]  # the paper's 10x AV-grade: 1.0 - 1.5
  # Without the arm the section is not there (first-edition sweeps).
  plain = _quantity_rows(equal_steps=False)
  assert (
      report.quantity_protocols_lines(run_groups.group_by_setting(plain), plain)
      == []
  )


def test_a_quantity_sweep_with_the_equal_steps_arm_reports_end_to_end(tmp_path):
  sweep_rows.write_rows(tmp_path, _quantity_rows())
  path = report.write_report(str(tmp_path))
  with open(path) as f:
    text = f.read()
  assert "## Quantity vs quality, both protocols" in text
  assert "| AV-grade · 10 h · 120 steps | equal steps |" in text
