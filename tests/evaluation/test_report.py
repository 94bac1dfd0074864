"""Metric files: JSON (NaN as NaN, atomic), flat CSV, tables, step-curve rows."""

import csv
import json
import math
import os
import pathlib

import numpy as np
import pytest

from avplan_jax import config_identity
from avplan_jax.evaluation import report
from avplan_jax.sweeps import results

REPO = pathlib.Path(__file__).resolve().parents[2]

METRICS = {
    "ade": np.float32(0.5),
    "num": np.int64(3),
    "nan": float("nan"),
    "curve": [1.0, 2.0],
    "nested": {"flag": np.bool_(True), "name": "x"},
}


def test_json_round_trip_keeps_nan_and_inf(tmp_path):
  path = report.write_json(METRICS, str(tmp_path / "sub" / "m.json"))
  loaded = json.load(open(path, encoding="utf-8"))
  nan = loaded.pop("nan")
  assert isinstance(nan, float) and math.isnan(nan)
  assert loaded == {
      "ade": 0.5,
      "num": 3,
      "curve": [1.0, 2.0],
      "nested": {"flag": True, "name": "x"},
  }
  # NaN and inf as Python's json writes them (what ml_collections writes for
  # an infinite config field), and no temporary file left beside.
  report.write_json({"a": math.nan, "b": [math.inf, -math.inf]}, path)
  assert open(path, encoding="utf-8").read() == (
      '{\n "a": NaN,\n "b": [\n  Infinity,\n  -Infinity\n ]\n}'
  )
  assert os.listdir(tmp_path / "sub") == ["m.json"]


def test_old_null_for_nan_still_summarised_as_missing(tmp_path):
  """metrics.json of old evaluations held null for a NaN; readers skip it."""
  rows = [
      {"cell": "c", "seed": 0, "metrics": {"ade": 1.0, "share": 0.5}},
      {"cell": "c", "seed": 1, "metrics": {"ade": 3.0, "share": None}},
      {"cell": "c", "seed": 2, "metrics": {"ade": 2.0, "share": math.nan}},
  ]
  for row in rows:
    report.write_json(
        row, results.result_path(str(tmp_path), f"c{row['seed']}")
    )
  (entry,) = results.summarise(results.read_rows(str(tmp_path)))
  assert entry["ade_mean"] == 2.0 and entry["share_mean"] == 0.5


@pytest.mark.parametrize("study", ["quickstart", "quality_grid"])
def test_committed_rows_read_and_write_back_unchanged(study, tmp_path):
  """Every committed result file loads and is rewritten byte for byte."""
  folder = REPO / "results" / study
  paths = sorted((folder / "results").glob("*.json")) + [
      folder / "summary.json"
  ]
  assert len(paths) > 1
  for path in paths:
    text = path.read_text(encoding="utf-8")
    again = report.write_json(json.loads(text), str(tmp_path / path.name))
    assert open(again, encoding="utf-8").read() == text, path


def test_unsupported_value_named():
  with pytest.raises(TypeError, match="cannot write a object metric"):
    report.to_jsonable({"bad": object()})


def test_flatten_and_metrics_csv(tmp_path):
  flat = config_identity.flatten(METRICS, sequences=True)
  assert list(flat) == [
      "ade",
      "num",
      "nan",
      "curve.0",
      "curve.1",
      "nested.flag",
      "nested.name",
  ]
  path = report.write_metrics_csv(METRICS, str(tmp_path / "m.csv"))
  rows = list(csv.reader(open(path, encoding="utf-8")))
  assert rows[0] == ["metric", "value"]
  assert rows[1] == ["ade", "0.5"] and rows[3] == ["nan", "nan"]
  assert rows[4] == ["curve.0", "1.0"] and len(rows) == 8


def test_table_csv_union_of_columns(tmp_path):
  path = report.write_table_csv(
      [{"a": 1, "b": 2}, {"a": 3, "c": 4}], str(tmp_path / "t.csv")
  )
  rows = list(csv.DictReader(open(path, encoding="utf-8")))
  assert rows == [{"a": "1", "b": "2", "c": ""}, {"a": "3", "b": "", "c": "4"}]


def test_step_error_rows():
  rows = report.step_error_rows(
      {"step_error": [0.1, 0.2], "step_count": [5, 4]}
  )
  assert rows == [
      {"step": 1, "time_s": 0.1, "error_m": 0.1, "count": 5},
      {"step": 2, "time_s": 0.2, "error_m": 0.2, "count": 4},
  ]
