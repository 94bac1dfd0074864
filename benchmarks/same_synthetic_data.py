r"""Are two generated synthetic datasets the same, bit for bit?

  python -m benchmarks.same_synthetic_data DIR_A DIR_B

For speed work on the generator (issue 32), whose data must not change (the
second edition's rows were made from data of frozen code): generate a dataset
before and after a change (e.g. `experiments.make_synthetic --hours 0.25` at
two seeds, and once with another --block_scenes or --workers) and compare.
Same arrays in DIR/scenes.zarr, each with the same dtype, shape and bytes, and
road_map.json, synthetic.json and expert_events.json byte for byte. Prints one
line per array and file; exits 0 when all are the same, 1 at any difference and
2 when a folder holds no dataset (as `diff` does). The world fingerprint test
(tests/synthetic/test_synthetic_generate.py) pins two tiny scenes; this checks
whole datasets against each other.
"""

from __future__ import annotations

import os

from absl import app
import zarr

from avplan_jax import cli
from avplan_jax.data import road_map as rm
from avplan_jax.synthetic.dataset import generate

JSON_FILES = (rm.ROAD_MAP_FILE, generate.INFO_FILE, generate.EVENTS_FILE)


def _file_bytes(path: str) -> bytes | None:
  """The bytes of the file at `path`, None if there is none."""
  if not os.path.exists(path):
    return None
  with open(path, "rb") as f:
    return f.read()


def compare(dir_a: str, dir_b: str) -> list[tuple[str, bool]]:
  """(name, same) for every zarr array (by name, over both datasets) and each
  of `JSON_FILES` of the datasets in folders `dir_a` and `dir_b`.

  An array is the same when both have it with one dtype, shape and content
  (its raw bytes: NaN payloads and -0.0 count); a file when both have it with
  the same bytes.
  """
  root_a = zarr.open_group(os.path.join(dir_a, generate.ZARR_NAME), mode="r")
  root_b = zarr.open_group(os.path.join(dir_b, generate.ZARR_NAME), mode="r")
  names_a, names_b = set(root_a.array_keys()), set(root_b.array_keys())
  found = []
  for name in sorted(names_a | names_b):
    same = name in names_a and name in names_b
    if same:
      a, b = root_a[name][...], root_b[name][...]
      same = (
          a.dtype == b.dtype
          and a.shape == b.shape
          and a.tobytes() == b.tobytes()
      )
    found.append((name, same))
  for name in JSON_FILES:
    a = _file_bytes(os.path.join(dir_a, name))
    found.append(
        (name, a is not None and a == _file_bytes(os.path.join(dir_b, name)))
    )
  return found


_TROUBLE = 2  # the exit status of a usage error: not a verdict on the data


def main(argv) -> int:
  """Compares the datasets in folders argv[1] and argv[2]; the exit status."""
  if len(argv) != 3:
    raise app.UsageError(
        f"expected two dataset folders, got {argv[1:]}", exitcode=_TROUBLE
    )
  for folder in argv[1:]:
    if not os.path.isdir(os.path.join(folder, generate.ZARR_NAME)):
      raise app.UsageError(
          f"{folder}: no {generate.ZARR_NAME} in it, so no generated "
          "synthetic dataset (make one with experiments.make_synthetic)",
          exitcode=_TROUBLE,
      )
  found = compare(argv[1], argv[2])
  for name, same in found:
    print(f"  {name}: {'same' if same else 'DIFFERENT'}")
  differing = [name for name, same in found if not same]
  print(f"DIFFERENT: {', '.join(differing)}" if differing else "IDENTICAL")
  return 1 if differing else 0


if __name__ == "__main__":
  cli.run(main)
