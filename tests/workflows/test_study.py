"""The study in parts: published rows are picked up, parts skip, budgets stop."""

import csv
import json
import os
import subprocess

import jax

from avplan_jax import config_identity
from avplan_jax.evaluation import report
from avplan_jax.sweeps import parts
from avplan_jax.sweeps import plan
from avplan_jax.sweeps import results
from avplan_jax.workflows import sweep_runner as runner
from avplan_jax.workflows import study
from configs.sweeps import cell, make_sweep
from configs.sweeps import study_plan
from tests import sweep_rows


def _sweep(name="toy", cells=("a", "b")):
  return make_sweep(
      "quickstart",
      name,
      [cell(c, degrade__range_m=20.0) for c in cells],
      seeds=(0, 1),
  )


def _fake_run_sweep(calls):
  """Stands in for `runner.run_sweep`: writes each selected run's row."""

  def run_sweep(sweep_config, workdir, cells=()):
    calls.append((sweep_config.sweep.name, tuple(cells)))
    for run in runner.select_runs(plan.expand(sweep_config), cells):
      if runner.finished_row(workdir, run) is not None:
        continue  # as the runner: a run with its row is not made again
      report.write_json(
          {
              "cell": run.cell,
              "seed": run.seed,
              "run": run.name,
              "edition": results.EDITION,
              "config": config_identity.as_json(run.config),
              "config_hash": run.config_hash,
              "metrics": {"ade": 1.0},
          },
          results.result_path(workdir, run.name),
      )
    results.write_summary(
        workdir, results.summarise(results.read_rows(workdir))
    )

  return run_sweep


def _parts():
  return parts.parts_of("toy", _sweep())


def _publish(tmp_path, study_parts):
  """Runs `study_parts` in a first workdir; returns the results root."""
  results_root = str(tmp_path / "results")
  study.run_study(
      study_parts,
      str(tmp_path / "first"),
      results_root,
      run_sweep=_fake_run_sweep([]),
      say=lambda _: None,
  )
  return results_root


def test_runs_every_part_and_publishes_rows_summary_and_log(tmp_path):
  calls = []
  left = study.run_study(
      _parts(),
      str(tmp_path / "work"),
      str(tmp_path / "results"),
      run_sweep=_fake_run_sweep(calls),
      say=lambda _: None,
  )
  assert left == []
  assert calls == [("toy", ("a",)), ("toy", ("b",))]
  published = tmp_path / "results" / "toy"
  assert sorted(os.listdir(published / "results")) == [
      "a__seed0.json",
      "a__seed1.json",
      "b__seed0.json",
      "b__seed1.json",
  ]
  assert (published / "summary.csv").exists()
  with open(published / "parts.csv") as f:
    log = list(csv.DictReader(f))
  assert [row["cells"] for row in log] == ["a", "b"]
  assert all(row["runs_made"] == "2" for row in log)
  # The numeric stack is named, since no config field records it.
  assert all(f"jax {jax.__version__}" in row["machine"] for row in log)


def test_a_fresh_workdir_picks_up_published_rows_and_runs_nothing(tmp_path):
  results_root = _publish(tmp_path, _parts())
  calls = []
  left = study.run_study(
      _parts(),
      str(tmp_path / "second"),
      results_root,
      run_sweep=_fake_run_sweep(calls),
      say=lambda _: None,
  )
  assert calls == [] and left == []
  assert len(os.listdir(tmp_path / "second" / "toy" / "results")) == 4


def test_a_published_row_of_other_settings_is_not_reused(tmp_path):
  results_root = _publish(tmp_path, _parts())
  row_path = tmp_path / "results" / "toy" / "results" / "a__seed0.json"
  row = json.loads(row_path.read_text())
  row["config"]["train"]["epochs"] = 99
  row_path.write_text(json.dumps(row))
  calls = []
  study.run_study(
      _parts(),
      str(tmp_path / "second"),
      results_root,
      run_sweep=_fake_run_sweep(calls),
      say=lambda _: None,
  )
  assert calls == [("toy", ("a",))]


def test_no_part_starts_after_the_budget(tmp_path):
  now = iter([0.0, 0.0, 0.0, 10.0, 10.0, 10.0, 10.0])
  calls = []
  left = study.run_study(
      _parts(),
      str(tmp_path / "work"),
      str(tmp_path / "results"),
      hours=5 / 3600,
      run_sweep=_fake_run_sweep(calls),
      clock=lambda: next(now),
      say=lambda _: None,
  )
  assert calls == [("toy", ("a",))]
  assert [p.steps[0].cells for p in left] == [("b",)]


def test_dry_run_lists_and_runs_nothing(tmp_path):
  said, calls = [], []
  left = study.run_study(
      _parts(),
      str(tmp_path / "work"),
      str(tmp_path / "results"),
      dry_run=True,
      run_sweep=_fake_run_sweep(calls),
      say=said.append,
  )
  assert calls == [] and len(left) == 2
  assert all("todo" in line for line in said)


def test_dry_run_counts_published_rows_but_writes_nothing(tmp_path):
  results_root = _publish(tmp_path, _parts()[:1])
  said = []
  left = study.run_study(
      _parts(),
      str(tmp_path / "second"),
      results_root,
      dry_run=True,
      run_sweep=_fake_run_sweep([]),
      say=said.append,
  )
  # Part a's rows are published (done), part b is still to run.
  assert [p.steps[0].cells for p in left] == [("b",)]
  assert any("done" in line for line in said)
  assert not (tmp_path / "second").exists()


def test_study_plan_covers_every_cell_of_the_six_experiments_once():
  parts = study_plan.parts("quickstart")
  runs = [
      (step.sweep_config.sweep.name, c)
      for part in parts
      for step in part.steps
      for c in step.cells
  ]
  assert len(runs) == len(set(runs))
  by_sweep = {}
  for sweep, c in runs:
    by_sweep.setdefault(sweep, set()).add(c)
  from configs.sweeps import (
      finetune_grid,
      geometric,
      influence,
      quality_grid,
      quantity_quality,
  )

  for module in (
      quality_grid,
      finetune_grid,
      geometric,
      influence,
      quantity_quality,
  ):
    config = module.get_config("quickstart")
    # Not the quantity sweep's equal-steps arm: the first edition never ran
    # it (the second edition's plan does).
    assert by_sweep[config.sweep.name] == {
        c["name"]
        for c in config.sweep.cells
        if quantity_quality.EQUAL_STEPS_SUFFIX not in c["name"]
    }
  assert any(
      quantity_quality.EQUAL_STEPS_SUFFIX in c["name"]
      for c in quantity_quality.get_config("quickstart").sweep.cells
  )
  # A fine-tuned cell runs in the same part as its base cell.
  for part in parts:
    names = [c for step in part.steps for c in step.cells]
    for name in names:
      if name.endswith("_ft"):
        assert name[:-3] in names


def test_a_run_of_another_sweeps_exact_config_borrows_its_row(tmp_path):
  calls = []
  first = parts.parts_of("toy", _sweep())
  # The same settings under other cell names, and one cell of its own.
  twin = make_sweep(
      "quickstart",
      "twin",
      [
          cell("same", degrade__range_m=20.0),
          cell("other", degrade__range_m=40.0),
      ],
      seeds=(0, 1),
  )
  said = []
  study.run_study(
      first[:1] + parts.parts_of("twin", twin),
      str(tmp_path / "work"),
      str(tmp_path / "results"),
      run_sweep=_fake_run_sweep(calls),
      say=said.append,
  )
  # "same" is never made (its rows come from toy/a); its part only publishes.
  assert calls == [("toy", ("a",)), ("twin", ("same",)), ("twin", ("other",))]
  with open(tmp_path / "results" / "twin" / "parts.csv") as f:
    assert [r["runs_made"] for r in csv.DictReader(f)] == ["0", "2"]
  with open(
      tmp_path / "results" / "twin" / "results" / "same__seed1.json"
  ) as f:
    row = json.load(f)
  assert row["run"] == "same__seed1" and row["cell"] == "same"
  assert row["sweep"] == "twin" and row["copied_from"] == "toy/a__seed1"
  assert row["metrics"] == {"ade": 1.0}
  assert any("toy/a__seed0 -> same__seed0" in line for line in said)


def test_a_part_made_only_of_borrowed_rows_is_published(tmp_path):
  calls = []
  twin = make_sweep(
      "quickstart", "twin", [cell("same", degrade__range_m=20.0)], seeds=(0, 1)
  )
  study.run_study(
      parts.parts_of("toy", _sweep())[:1] + parts.parts_of("twin", twin),
      str(tmp_path / "work"),
      str(tmp_path / "results"),
      run_sweep=_fake_run_sweep(calls),
      say=lambda _: None,
  )
  published = tmp_path / "results" / "twin"
  assert sorted(os.listdir(published / "results")) == [
      "same__seed0.json",
      "same__seed1.json",
  ]
  assert (published / "summary.csv").exists()
  with open(published / "parts.csv") as f:
    assert [row["runs_made"] for row in csv.DictReader(f)] == ["0"]


def test_source_commit_is_dirty_for_code_changes_not_for_results(tmp_path):
  def git(*args):
    subprocess.run(
        ["git", *args], cwd=tmp_path, check=True, capture_output=True
    )

  git("init", "-q")
  (tmp_path / "code.py").write_text("x = 1\n")
  (tmp_path / "results").mkdir()
  (tmp_path / "results" / "row.json").write_text("{}")
  git("add", ".")
  git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
  clean = study.source_commit(str(tmp_path))
  assert len(clean) == 40 and not clean.endswith("+dirty")
  (tmp_path / "results" / "row.json").write_text('{"ade": 1.0}')
  assert study.source_commit(str(tmp_path)) == clean
  (tmp_path / "code.py").write_text("x = 2\n")
  assert study.source_commit(str(tmp_path)) == clean + "+dirty"


def test_rewrite_published_remakes_views_from_the_rows(tmp_path):
  published = tmp_path / "results"
  grid = published / "grid"
  sweep_rows.write_rows(
      grid,
      [sweep_rows.row("av", s, 1.0 + 0.01 * s) for s in range(3)]
      + [sweep_rows.row("r20", s, 1.2, range_m=20.0) for s in range(3)],
  )
  (grid / "report.md").write_text("a report of older code")
  (published / "empty").mkdir()  # no rows: left alone
  written = study.rewrite_published(str(published))
  assert written == [str(grid / "report.md")]
  assert study.rewrite_published(str(published), ["empty"]) == []
  text = (grid / "report.md").read_text()
  assert text.startswith("# Sweep report: grid") and "## Findings" in text
  with open(grid / "summary.csv") as f:
    cells = [row["cell"] for row in csv.DictReader(f)]
  assert sorted(cells) == ["av", "r20"]
  assert not os.listdir(published / "empty")


REPOSITORY = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)


def _published_row_problems(rows_dir: str, runs: dict) -> tuple[list, int]:
  """(problems, rows of today's edition checked) of a published rows folder:
  every row must be sound (`results.integrity_problems`); a row of today's
  edition must also be its run's row under today's plan (`runs`: by name).
  An earlier edition's row was made by earlier code, so today's config
  identity is not its own: only its integrity is checked."""
  problems, current = [], 0
  for name in sorted(os.listdir(rows_dir)) if os.path.isdir(rows_dir) else []:
    if not name.endswith(".json"):
      continue
    with open(os.path.join(rows_dir, name), encoding="utf-8") as f:
      row = json.load(f)
    unsound = results.integrity_problems(row, name)
    problems += unsound
    if unsound or results.row_edition(row) != results.EDITION:
      continue
    current += 1
    run = runs.get(row["run"])
    if run is None:
      problems.append(f"{name}: no run {row['run']} in today's plan")
    elif runner.row_differences(row, run):
      problems.append(f"{name}: {runner.row_differences(row, run)}")
  return problems, current


def test_every_committed_study_row_is_sound_and_todays_are_their_runs_rows():
  # Guards the published study against a change of a default (the loader,
  # a solver) that would silently orphan its rows of today's edition: the
  # next sitting would redo them, or mix two experiments in one sweep.
  # Each plan's rows are checked where it publishes (the second edition's
  # beside the first's, under the same cell names).
  by_folder = {}
  for name, make in study_plan.PLANS.items():
    for part in make("study"):
      folder = os.path.join(study_plan.PLAN_RESULTS[name], part.name)
      for run in study.part_runs(part):
        by_folder.setdefault(folder, {})[run.name] = run
  rows = 0
  for folder, runs in by_folder.items():
    rows_dir = os.path.join(REPOSITORY, folder, "results")
    problems, _ = _published_row_problems(rows_dir, runs)
    assert problems == [], folder
    rows += len(results.read_rows(os.path.join(REPOSITORY, folder)))
  assert rows > 0, "no committed study rows found under results/"


def test_published_rows_check_catches_what_it_should(tmp_path):
  (run,) = [r for r in plan.expand(_sweep(cells=("a",))) if r.seed == 0]
  other = plan.expand(make_sweep("quickstart", "toy", [cell("a")], (0,)))[0]
  rows_dir = str(tmp_path / "results")

  def publish(edition, config_run, **changes):
    row = {
        "cell": run.cell,
        "seed": run.seed,
        "run": run.name,
        "config": config_identity.as_json(config_run.config),
        "config_hash": config_run.config_hash,
        "metrics": {"ade": 1.0},
        **({} if edition is None else {"edition": edition}),
    }
    row.update(changes)
    report.write_json(row, results.result_path(str(tmp_path), run.name))

  runs = {run.name: run}
  publish(results.EDITION, run)
  assert _published_row_problems(rows_dir, runs) == ([], 1)
  # Today's edition, another config: caught.
  publish(results.EDITION, other)
  (problem,), _ = _published_row_problems(rows_dir, runs)
  assert "degrade.range_m" in problem
  # The first edition (no field) of another config: sound, so it passes.
  publish(None, other)
  assert _published_row_problems(rows_dir, runs) == ([], 0)
  # ... but not once edited after it was made.
  publish(None, other, config_hash="0" * 12)
  (problem,), _ = _published_row_problems(rows_dir, runs)
  assert "is not the hash of its config" in problem


def test_the_sensor_mix_plan_runs_each_cell_of_its_sweep_once():
  from configs.sweeps import sensor_mix

  mix_parts = study_plan.PLANS["sensor_mix"]("quickstart")
  assert {part.name for part in mix_parts} == {"sensor_mix"}
  cells = [c for part in mix_parts for step in part.steps for c in step.cells]
  expected = [
      c["name"] for c in sensor_mix.get_config("quickstart").sweep.cells
  ]
  assert cells == expected  # one part per cell, in the sweep's order
  assert study_plan.PLANS["study"] is study_plan.parts


def test_the_findings_page_counts_the_whole_plan_when_fewer_parts_run(
    tmp_path, monkeypatch
):
  # A plan cut to a budget runs some of its parts; the page must still count
  # the runs of the whole plan, so it says the cut ones are missing.
  pages = []
  monkeypatch.setattr(
      study, "write_findings_page", lambda root, plan: pages.append(plan)
  )
  every = parts.parts_of("toy", _sweep())
  study.run_study(
      every[:1],
      str(tmp_path / "work"),
      str(tmp_path / "results"),
      run_sweep=_fake_run_sweep([]),
      say=lambda _: None,
      plan_parts=every,
  )
  assert pages == [every]
  study.gather(
      every[:1],
      str(tmp_path / "work"),
      str(tmp_path / "results"),
      say=lambda _: None,
      plan_parts=every,
  )
  assert pages == [every, every]
