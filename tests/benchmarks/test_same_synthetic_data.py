"""The bit-for-bit comparison of two synthetic datasets finds what differs."""

import os
import shutil

from absl import app
import numpy as np
import pytest
import zarr

from avplan_jax.synthetic.dataset import generate
from benchmarks import same_synthetic_data

_ROWS = np.dtype([("centroid", "<f8", (2,)), ("track_id", "<u8")])


def _dataset(folder, centroid_x=1.5):
  root = zarr.open_group(os.path.join(folder, generate.ZARR_NAME), mode="w")
  rows = np.zeros(3, _ROWS)
  rows["centroid"][:, 0] = [centroid_x, 2.0, 3.0]
  rows["track_id"] = [1, 2, 3]
  root.array("agents", rows)
  root.array("scenes", np.arange(4, dtype=np.int64))
  for name in same_synthetic_data.JSON_FILES:
    with open(os.path.join(folder, name), "w") as f:
      f.write('{"seed": 0}')
  return folder


def _differing(a, b):
  return [n for n, same in same_synthetic_data.compare(a, b) if not same]


def test_the_same_data_is_identical_and_exits_0(tmp_path, capsys):
  a, b = _dataset(str(tmp_path / "a")), _dataset(str(tmp_path / "b"))
  assert _differing(a, b) == []
  assert same_synthetic_data.main(["prog", a, b]) == 0
  assert capsys.readouterr().out.strip().endswith("IDENTICAL")


def test_a_sign_bit_a_file_and_a_missing_array_differ(tmp_path, capsys):
  a = _dataset(str(tmp_path / "a"), centroid_x=0.0)
  # -0.0 == 0.0 as numbers: only the bits differ.
  b = _dataset(str(tmp_path / "b"), centroid_x=-0.0)
  assert _differing(a, b) == ["agents"]
  with open(os.path.join(b, generate.EVENTS_FILE), "w") as f:
    f.write('{"seed": 1}')
  shutil.rmtree(os.path.join(b, generate.ZARR_NAME, "scenes"))
  assert _differing(a, b) == ["agents", "scenes", generate.EVENTS_FILE]
  assert same_synthetic_data.main(["prog", a, b]) == 1
  assert "DIFFERENT: agents, scenes" in capsys.readouterr().out


def test_a_folder_without_a_dataset_is_a_usage_error_naming_it(tmp_path):
  a = _dataset(str(tmp_path / "a"))
  empty = str(tmp_path / "empty")
  os.makedirs(empty)
  with pytest.raises(app.UsageError, match="empty: no scenes.zarr") as error:
    same_synthetic_data.main(["prog", a, empty])
  assert error.value.exitcode == 2
  with pytest.raises(app.UsageError, match="two dataset folders"):
    same_synthetic_data.main(["prog", a])
