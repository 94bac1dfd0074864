"""Rerunning a committed row: a tiny row reruns to its own metrics, and a
tampered metric, or a row of other code, is reported as such."""

import json
import os

import pytest

from avplan_jax.config_overrides import apply_overrides
from avplan_jax.sweeps import results
from avplan_jax.workflows import rerun_row
from avplan_jax.workflows import run_environment
from avplan_jax.workflows import sweep_runner as runner
from configs.sweeps import cell
from tests.tiny_sweep import tiny_sweep

RUN = "av_grade__seed0"


@pytest.fixture(scope="module")
def tiny_row(tmp_path_factory):
  """(row path, data root, rerun workdir, check_row's answer) of a tiny
  AV-grade row rerun once."""
  root = tmp_path_factory.mktemp("rerun")
  data = str(root / "data")
  workdir = str(root / "sweep")
  config = apply_overrides(
      tiny_sweep(data, cells=[cell("av_grade")]),
      {  # a shorter evaluation: its compile and steps are most of the cost
          "eval.closed_loop_agents": "log_replay",
          "eval.closed_loop_max_steps": 20,
          "eval.open_loop_frame_stride": 4,
      },
  )
  runner.run_sweep(config, workdir)
  path = results.result_path(workdir, RUN)
  scratch = str(root / "rerun")
  return path, data, scratch, rerun_row.check_row(path, scratch, data_root=data)


def test_a_tiny_row_reruns_to_its_metrics(tiny_row):
  path, _, scratch, (comparisons, notes, new) = tiny_row
  with open(path) as f:
    row = json.load(f)
  assert new["run"] == RUN and new["config_hash"] == row["config_hash"]
  assert os.path.exists(results.result_path(scratch, RUN))  # run afresh there
  by_name = {c.name: c for c in comparisons}
  assert set(by_name) == set(row["metrics"])
  assert by_name["train_seconds"].verdict == rerun_row.NOT_JUDGED
  judged = [c for c in comparisons if c.verdict != rerun_row.NOT_JUDGED]
  assert len(judged) > 20
  assert [c.name for c in judged if c.verdict != rerun_row.WITHIN] == []
  assert by_name["ade"].recorded == pytest.approx(by_name["ade"].rerun, 1e-6)
  # Same code and software: the only note is that a row made outside the
  # study has no parts.csv line naming its commit.
  assert notes == ["no code commit recorded for the row (no parts.csv line)"]


def test_a_tampered_metric_is_reported_as_differing(tiny_row, tmp_path):
  path, data, scratch, _ = tiny_row
  with open(path) as f:
    row = json.load(f)
  row["metrics"]["ade"] += 0.01
  row["metrics"]["collisions"] += 1
  tampered = tmp_path / "results" / f"{RUN}.json"
  tampered.parent.mkdir()
  tampered.write_text(json.dumps(row))
  # The same scratch workdir: its rerun of this config is reused, so the
  # tampered figures meet the rerun's without training again.
  comparisons, _, _ = rerun_row.check_row(
      str(tampered), scratch, data_root=data
  )
  differing = {c.name: c for c in comparisons if c.verdict == rerun_row.DIFFERS}
  assert sorted(differing) == ["ade", "collisions"]
  assert differing["ade"].difference == pytest.approx(-0.01, abs=1e-9)
  assert differing["collisions"].difference == -1.0
  text = rerun_row.format_report(comparisons, [], RUN)
  assert "does not reproduce the row" in text
  assert len([line for line in text.splitlines() if "differs" in line]) == 2


def test_a_row_of_earlier_code_says_why_it_may_differ():
  row = {
      "config_hash": "aaaaaaaaaaaa",
      "environment": {
          "constraints_sha256": "old",
          "python": "3.11.7",
          "packages": {"jax": "0.4.30", "numpy": "1.26.4"},
      },
  }
  now = {
      "constraints_sha256": "new",
      "python": "3.11.7",
      "packages": {"jax": "0.4.31", "numpy": "1.26.4"},
  }
  notes = rerun_row.provenance_notes(row, "abc", "def", now, "bbbbbbbbbbbb")
  assert notes == [
      f"row made by edition 1 of the code, this is edition {results.EDITION}: "
      "its numbers are expected to differ",
      "the row's config hashes as bbbbbbbbbbbb today, recorded aaaaaaaaaaaa "
      "(the identity rules changed since)",
      "row made by commit abc, now def",
      "constraints.txt differs from the one the row was made with",
      "jax 0.4.30 then, 0.4.31 now",
      "the row records no CPU (made before rows carried it): XLA compiles "
      "for the CPU it runs on, so on another CPU model a training can round "
      "differently and drift",
  ]
  text = rerun_row.format_report(
      rerun_row.compare_metrics({"ade": 2.0}, {"ade": 2.5}), notes, "r"
  )
  assert "expected, not a failure" in text
  # A first-edition row records no versions, and says so.
  bare = {"config_hash": "x", "edition": results.EDITION}
  assert rerun_row.provenance_notes(
      bare, "abc", "abc", run_environment.environment(), "x"
  ) == ["the row records no package versions (made before rows carried them)"]


def test_a_row_made_on_another_cpu_says_so():
  now = run_environment.environment()
  cpu_then = {"model": "Some Xeon", "vector_extensions": ["avx2", "avx512f"]}
  row = {
      "config_hash": "x",
      "edition": results.EDITION,
      "environment": {**now, "cpu": cpu_then},
  }
  notes = rerun_row.provenance_notes(row, "abc", "abc", now, "x")
  assert len(notes) == 1
  assert notes[0].startswith("made on Some Xeon (avx2, avx512f), now ")
  row["environment"]["cpu"] = now["cpu"]
  assert rerun_row.provenance_notes(row, "abc", "abc", now, "x") == []


def test_recorded_commit_is_read_from_the_sweeps_parts_log(tmp_path):
  (tmp_path / "results").mkdir()
  (tmp_path / "parts.csv").write_text(
      "part,cells,runs_made,commit,machine,started_utc,wall_s\n"
      "0,a a_ft,2,c0,m,t,1\n"
      "1,b,0,c1,m,t,1\n"
      "2,b,1,c2,m,t,1\n"
  )
  row_path = str(tmp_path / "results" / "b__seed0.json")
  assert rerun_row.recorded_commit(row_path, "b") == "c2"
  assert rerun_row.recorded_commit(row_path, "a") == "c0"
  assert rerun_row.recorded_commit(row_path, "z") is None
