"""End to end: a two-cell sweep (one fine-tuned) on a tiny synthetic world.

Checks the runner's contract: one row per run, written atomically; the base model
of a cell and of its fine-tuned twin is trained once; a rerun recomputes nothing;
--dry_run lists the runs with their state; the summary, report and figures exist.
"""

import os
import shutil

import pytest

from avplan_jax import config_identity
from avplan_jax.config_overrides import apply_overrides
from avplan_jax.evaluation import report
from avplan_jax.sweeps import findings
from avplan_jax.sweeps import plan
from avplan_jax.sweeps import results
from avplan_jax.workflows import run_environment
from avplan_jax.workflows import sweep_runner as runner
from tests.tiny_sweep import tiny_sweep


def _sweep(root):
  return tiny_sweep(root)  # AV-grade and its fine-tuned twin, one seed: fast


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
  root = tmp_path_factory.mktemp("sweep")
  config = _sweep(root / "data")
  workdir = str(root / "work")
  summary = runner.run_sweep(config, workdir)
  return config, workdir, summary


def test_one_row_per_run_with_metrics(finished):
  config, workdir, summary = finished
  rows = {r["run"]: r for r in results.read_rows(workdir)}
  assert sorted(rows) == ["av_grade__seed0", "av_grade_ft__seed0"]
  for row in rows.values():
    m = row["metrics"]
    # Every 8th validation frame (the quickstart preset's open-loop stride)
    # of 2 scenes, but the last of each (no future to score).
    assert m["num_samples"] == 2 * len(range(0, 247, 8))
    assert m["num_scenes"] == 1 and m["simulated_steps"] > 0
    assert m["scene_steps"] >= m["simulated_steps"]
    assert m["ade"] > 0 and m["train_hours"] == pytest.approx(2 * 248 / 36000)
    # Per-scene sums, for the intervals: they add up to the row's numbers.
    open_loop, closed = (
        row["per_scene"]["open_loop"],
        row["per_scene"]["closed_loop"],
    )
    assert len(open_loop["scene_index"]) == 2
    assert sum(open_loop["num_samples"]) == m["num_samples"]
    assert sum(open_loop["ade_sum"]) / m["num_samples"] == pytest.approx(
        m["ade"]
    )
    assert sum(closed["collisions"]) == m["collisions"]
    assert sum(closed["simulated_steps"]) == m["simulated_steps"]
    assert sum(closed["scene_steps"]) == m["scene_steps"]
  assert rows["av_grade__seed0"]["metrics_before_finetune"] is None
  assert rows["av_grade__seed0"]["per_scene_before_finetune"] is None
  assert rows["av_grade_ft__seed0"]["per_scene_before_finetune"] == (
      rows["av_grade__seed0"]["per_scene"]
  )
  tuned = rows["av_grade_ft__seed0"]
  assert tuned["metrics"]["finetune_hours"] == pytest.approx(248 / 36000)
  # The fine-tuned row's "before" numbers are the plain cell's numbers.
  assert tuned["metrics_before_finetune"]["ade"] == pytest.approx(
      rows["av_grade__seed0"]["metrics"]["ade"]
  )
  assert [e["cell"] for e in summary] == ["av_grade", "av_grade_ft"]
  # Each phase's budget as it ran (TINY: 1 epoch, fine-tuning 1 epoch).
  plain = rows["av_grade__seed0"]["metrics"]
  assert plain["base_train_steps"] == plain["train_steps"] > 0
  assert plain["train_epochs"] == 1.0 and plain["finetune_steps"] == 0
  tuned_metrics = rows["av_grade_ft__seed0"]["metrics"]
  assert tuned_metrics["base_train_steps"] == plain["train_steps"]
  assert tuned_metrics["finetune_steps"] == tuned_metrics["train_steps"] > 0
  assert tuned_metrics["finetune_epochs"] == 1.0
  # Each row names its sweep's criteria edition (the current one by default)
  # and the pins file it ran from.
  for row in rows.values():
    assert row["criteria_edition"] == findings.CRITERIA_EDITION
    environment = row["environment"]
    assert environment["constraints_sha256"] == run_environment.file_sha256(
        run_environment.CONSTRAINTS_FILE
    )
    assert len(environment["constraints_sha256"]) == 64
    assert environment["packages"]["jax"]
    # TINY trains on one host device, in this one process.
    assert environment["devices"] == {
        "platform": "cpu",
        "devices": 1,
        "processes": 1,
    }


def test_a_reused_row_takes_its_sweeps_criteria_edition(
    finished, tmp_path, monkeypatch
):
  config, workdir, _ = finished
  workdir = str(shutil.copytree(workdir, tmp_path / "work"))

  def fail(*args, **kwargs):
    raise AssertionError("a finished sweep must not train again")

  monkeypatch.setattr(runner.train_loop, "train_and_evaluate", fail)
  monkeypatch.setattr(runner.train_loop, "finetune", fail)
  first = apply_overrides(config, {"sweep.criteria_edition": 1})
  before = {r["run"]: r for r in results.read_rows(workdir)}
  runner.run_sweep(first, workdir, write_report=False)
  after = {r["run"]: r for r in results.read_rows(workdir)}
  assert {r["criteria_edition"] for r in after.values()} == {1}
  for name, row in after.items():  # the numbers are the rows' own
    assert row["metrics"] == before[name]["metrics"]
  with pytest.raises(ValueError, match="criteria edition 3"):
    runner.run_sweep(
        apply_overrides(config, {"sweep.criteria_edition": 3}), workdir
    )


def test_base_model_trained_once_and_shared(finished):
  config, workdir, _ = finished
  runs = plan.expand(config)
  dirs = [runner.run_dirs(workdir, r.config) for r in runs]
  assert dirs[0].train == dirs[1].train and dirs[1].finetune is not None
  assert sorted(os.listdir(os.path.join(workdir, "runs"))) == [
      os.path.basename(dirs[0].train)
  ]


def test_rerun_skips_everything(finished, monkeypatch, capfd):
  config, workdir, _ = finished

  def fail(*args, **kwargs):
    raise AssertionError("a finished sweep must not train again")

  monkeypatch.setattr(runner.train_loop, "train_and_evaluate", fail)
  monkeypatch.setattr(runner.train_loop, "finetune", fail)
  capfd.readouterr()
  summary = runner.run_sweep(config, workdir, write_report=False)
  assert len(summary) == 2
  # A line per run, no sweep-level bar for the runs' own bars to nest under.
  out, err = capfd.readouterr()
  assert [l for l in out.splitlines() if l.startswith("[sweep]")] == [
      f"[sweep] run {i}/2: {name}__seed0"
      for i, name in enumerate(("av_grade", "av_grade_ft"), 1)
  ], out
  assert "run/s" not in err and "\x1b[" not in err


def test_outputs_and_dry_run(finished, capsys):
  config, workdir, _ = finished
  for name in ("summary.csv", "summary.json", "report.md", "sweep.json"):
    assert os.path.getsize(os.path.join(workdir, name)) > 0
  assert os.listdir(os.path.join(workdir, "figures"))
  runner.run_sweep(config, workdir, dry_run=True)
  listing = capsys.readouterr().out.splitlines()
  assert len(listing) == 2 and all(" done " in line for line in listing)
  assert "+finetune" in listing[1]
  with pytest.raises(ValueError, match="unknown cells"):
    runner.run_sweep(config, workdir, cells=["nope"], dry_run=True)


def test_rows_of_another_config_are_set_aside_never_reused(
    finished, tmp_path, monkeypatch
):
  config, workdir, _ = finished
  workdir = str(shutil.copytree(workdir, tmp_path / "work"))
  # A field outside the base model's and the evaluation's keys: the plain
  # cell's row must be made again, from the same model and evaluation.
  changed = apply_overrides(config, {"finetune.learning_rate_factor": 0.5})
  summary = runner.run_sweep(
      changed, workdir, cells=["av_grade"], write_report=False
  )
  assert [e["cell"] for e in summary] == ["av_grade"]
  (row,) = results.read_rows(workdir)
  assert row["config"]["finetune"]["learning_rate_factor"] == 0.5
  (new_run,) = [r for r in plan.expand(changed) if r.cell == "av_grade"]
  assert row["config_hash"] == new_run.config_hash
  # Both old rows (the unselected fine-tuned one too) were set aside, not lost.
  aside = sorted(os.listdir(os.path.join(workdir, "results", "superseded")))
  assert [name.split("__")[0] for name in aside] == ["av_grade", "av_grade_ft"]
  assert len(os.listdir(os.path.join(workdir, "runs"))) == 1  # same base model

  # The original config again: its rows come back without any training.
  def fail(*args, **kwargs):
    raise AssertionError("rows of this config exist: nothing to train")

  monkeypatch.setattr(runner.train_loop, "train_and_evaluate", fail)
  monkeypatch.setattr(runner.train_loop, "finetune", fail)
  summary = runner.run_sweep(config, workdir, write_report=False)
  assert [e["cell"] for e in summary] == ["av_grade", "av_grade_ft"]
  assert all(
      r["config"]["finetune"]["learning_rate_factor"] == 0.1
      for r in results.read_rows(workdir)
  )


def test_summary_table_says_which_rate():
  entry = {
      "cell": "a",
      "seeds": 1,
      "ade_mean": 1.0,
      "collision_rate_mean": 0.01,
      "collision_rate_per_simulated_step_mean": 0.02,
  }
  table = runner.summary_table([entry])
  assert "collisions/scene step" in table and "collisions/sim. step" in table
  assert "reactive" not in table
  entry.update(
      reactive_collision_rate_mean=0.005, passive_rear_collision_share_mean=0.5
  )
  table = runner.summary_table([entry])
  assert "reactive coll./scene step" in table and "0.5000" in table


def test_summary_table_fits_100_columns_and_keeps_every_figure():
  entries = [
      {
          "cell": name,
          "seeds": 3,
          **{
              f"{key}_{part}": value
              for key in (
                  "ade",
                  "fde",
                  "collision_rate",
                  "collision_rate_per_simulated_step",
                  "off_reference_rate",
                  "reactive_collision_rate",
                  "passive_rear_collision_share",
              )
              for part, value in (
                  ("mean", 1234.5678),
                  ("low", -0.1234),
                  ("high", 98765.4321),
              )
          },
      }
      for name in ("av_grade", "range_20m_fov_70deg_iou_0.5_rot_10deg_ft" * 2)
  ]
  table = runner.summary_table(entries)
  assert max(len(line) for line in table.splitlines()) <= 100
  # 7 metrics x 2 cells, each with its mean and interval.
  assert table.count("[-0.1234, 98765.4321]") == 14
  assert table.count("1234.5678") == 14
  # A cell name too long for the column takes a line of its own, whole.
  assert entries[1]["cell"] in [line.strip() for line in table.splitlines()]
  assert "passive rear share" in table


def test_a_row_of_an_earlier_edition_is_never_taken_for_todays(tmp_path):
  run, *_ = plan.expand(_sweep(tmp_path / "data"))
  workdir = str(tmp_path / "work")
  row = {
      "cell": run.cell,
      "seed": run.seed,
      "run": run.name,
      "config": config_identity.as_json(run.config),
      "config_hash": run.config_hash,
      "metrics": {"ade": 1.0},
  }  # no "edition": made before rows carried one
  report.write_json(row, results.result_path(workdir, run.name))
  assert runner.row_differences(row, run) == [
      ("edition", results.FIRST_EDITION, results.EDITION)
  ]
  assert runner.finished_row(workdir, run) is None
  line = runner.set_aside_stale_row(workdir, run)
  assert "(edition: row 1, now 2)" in line
  assert line.endswith(
      f"superseded/{run.name}__{run.config_hash}__edition1.json"
  )
  report.write_json(
      {**row, "edition": results.EDITION},
      results.result_path(workdir, run.name),
  )
  assert runner.finished_row(workdir, run)["metrics"] == {"ade": 1.0}


def test_trained_budget_is_the_phase_s_last_logged_step(tmp_path):
  (tmp_path / "metrics.jsonl").write_text(
      '{"phase": "train", "step": 50, "epoch": 0.5, "loss": 3.0}\n'
      '{"phase": "eval", "step": 93, "epoch": 1.0, "ade": 2.0}\n'
      '{"phase": "train", "step": 93, "epoch": 1.0, "loss": 2.0}\n'
      "\n"
  )
  assert runner.trained_budget(str(tmp_path), "train") == (93, 1.0)
  assert runner.trained_budget(str(tmp_path), "finetune") is None
  assert runner.trained_budget(str(tmp_path / "none"), "train") is None
