"""Do tfds' two shuffle paths write the same records? (RUN.md, sitting 5)

Builds the test scenes' sample records twice: in memory (as every build does
since 123f836), and with tfds' buffer at 1 kB so that every record goes
through its disk buckets, which needs TensorFlow. Run from the repository
root in an environment that has TensorFlow, e.g.

  python -m venv --system-site-packages /tmp/tfvenv
  /tmp/tfvenv/bin/pip install tensorflow-cpu
  PYTHONPATH=. /tmp/tfvenv/bin/python results/second_edition/checks/tfds_spill_order.py

Prints the record counts, whether the decoded samples and the shard files
are identical, and how many records went through the disk buckets.
"""

import filecmp
import os
import tempfile

import jax
import numpy as np
from tensorflow_datasets.core import shuffle

from avplan_jax.data import tfds_builders
from tests import scene_records

spilled_records = []
_add = shuffle._Bucket.add  # pylint: disable=protected-access


def _counted_add(bucket, key, data):
  spilled_records.append(key)
  return _add(bucket, key, data)


def build(folder: str, spill: bool) -> str:
  if spill:  # tfds' buffer, and the build's raise of it, at 1 kB
    shuffle.MAX_MEM_BUFFER_SIZE = 1024
    tfds_builders.shuffle_buffer_bytes = lambda: 1024
  return tfds_builders.build_sample_records(
      scene_records.ListSource(scene_records.straight_scenes()),
      scene_records.data_config(),
      folder,
  )


def main():
  shuffle._Bucket.add = _counted_add  # pylint: disable=protected-access
  root = tempfile.mkdtemp()
  in_memory = build(os.path.join(root, "in_memory"), spill=False)
  spilled = build(os.path.join(root, "spilled"), spill=True)
  a, b = (tfds_builders.open_samples(d) for d in (in_memory, spilled))
  print("records:", len(a), len(b))
  leaves = (
      jax.tree.leaves(r.read_batch(range(len(r)))) for r in (a, b)
  )
  print(
      "decoded samples identical:",
      all(np.array_equal(x, y) for x, y in zip(*leaves)),
  )
  shards = sorted(f for f in os.listdir(in_memory) if "array_record" in f)
  assert shards == sorted(
      f for f in os.listdir(spilled) if "array_record" in f
  )
  print(
      "shard files identical:",
      all(
          filecmp.cmp(
              os.path.join(in_memory, f), os.path.join(spilled, f), False
          )
          for f in shards
      ),
  )
  print("records written through disk buckets:", len(spilled_records))


if __name__ == "__main__":
  main()
