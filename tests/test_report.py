"""Metric files: JSON (NaN as null), flat CSV, tables, step-curve rows."""

import csv
import json

import numpy as np
import pytest

from avplan_jax.evaluation import report

METRICS = {
    "ade": np.float32(0.5),
    "num": np.int64(3),
    "nan": float("nan"),
    "curve": [1.0, 2.0],
    "nested": {"flag": np.bool_(True), "name": "x"},
}


def test_json_round_trip_with_nan_as_null(tmp_path):
  path = report.write_json(METRICS, str(tmp_path / "sub" / "m.json"))
  loaded = json.load(open(path, encoding="utf-8"))
  assert loaded == {
      "ade": 0.5,
      "num": 3,
      "nan": None,
      "curve": [1.0, 2.0],
      "nested": {"flag": True, "name": "x"},
  }


def test_unsupported_value_named():
  with pytest.raises(TypeError, match="cannot write a object metric"):
    report.to_jsonable({"bad": object()})


def test_flatten_and_metrics_csv(tmp_path):
  flat = report.flatten(METRICS)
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
