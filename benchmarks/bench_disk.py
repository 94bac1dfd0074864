r"""Disk per hour of driving: generated scenes, sample records, scene records.

  python -m benchmarks.bench_disk --config configs/base.py --hours=0.1
  python -m benchmarks.bench_disk --config configs/presets/quickstart.py

Generates (or reuses) a synthetic training set of --hours under --root, builds
its sample and scene records with the config's settings, and prints the bytes
on disk of each, per hour of driving. The figures in the README's "Where data
goes" and `provision.BYTES_PER_HOUR` come from this script.
"""

from __future__ import annotations

import os
import tempfile

from absl import flags
from ml_collections import config_flags

from avplan_jax import cli
from avplan_jax.workflows import provision
from avplan_jax.data import structs
from avplan_jax.data import tfds_builders

_CONFIG = config_flags.DEFINE_config_file(
    "config", "configs/base.py", "Config whose data settings are measured."
)
_HOURS = flags.DEFINE_float("hours", 0.1, "Hours of synthetic driving.")
_ROOT = flags.DEFINE_string(
    "root",
    os.path.join(tempfile.gettempdir(), "bench_disk"),
    "Data root (kept afterwards: a rerun reuses what is there).",
)


def folder_bytes(path: str) -> int:
  """Bytes on disk of the files under `path` (allocated blocks, not sizes)."""
  total = 0
  for root, _, files in os.walk(path):
    for name in files:
      total += os.stat(os.path.join(root, name)).st_blocks * 512
  return total


def main(argv) -> None:
  del argv
  config = _CONFIG.value
  with config.unlocked():
    config.data.root = _ROOT.value
    config.data.train_hours = _HOURS.value
  source = provision.scene_source(config, "train")
  hours = provision.source_hours(source)
  parts = {
      "synthetic scenes": provision.synthetic_dir(config, "train"),
      "sample records": tfds_builders.build_sample_records(source, config.data),
      "scene records": tfds_builders.build_scene_records(source, config.data),
  }
  print(
      f"{source.num_scenes} scenes, {hours:.3f} h of driving "
      f"({hours * structs.FRAMES_PER_HOUR:.0f} frames), frame_stride="
      f"{config.data.frame_stride}, load average {os.getloadavg()[0]:.1f}"
  )
  total = 0
  for name, path in parts.items():
    size = folder_bytes(path)
    total += size
    print(
        f"  {name:17s} {size / 2**20:8.1f} MiB  "
        f"{size / hours / 2**30:6.2f} GiB per hour  ({path})"
    )
  print(
      f"  {'total':17s} {total / 2**20:8.1f} MiB  "
      f"{total / hours / 2**30:6.2f} GiB per hour"
  )


if __name__ == "__main__":
  cli.run(main)
