r"""Ingest throughput: one process against Beam's DirectRunner, and disk size.

  python -m benchmarks.bench_ingest [--scenes 4,12] [--workers 1,2]

Builds the sample and scene records of each `--scenes` count of scenes (the
real L5 scene repeated as distinct scenes; hand-made ones if it is absent) with
the base config's sizes: in this process, then through the Beam pipeline on the
DirectRunner with each of `--workers` worker processes (multi_processing).
Prints samples/s end to end (start-up and jit compilation included: each Beam
worker compiles the sample cutter once), and the marginal rate between the
smallest and the largest count, where those fixed costs cancel (the rate a
large ingest approaches); then the disk size per sample, per scene and per
hour of driving (36,000 frames; `data.frame_stride` 1).
"""

from __future__ import annotations

import os
import tempfile
import time

from absl import app
from absl import flags

from avplan_jax.data import datasets
from avplan_jax.data import structs
from avplan_jax.data import tfds_builders
from benchmarks import bench_records
from configs import base

_SCENES = flags.DEFINE_list(
    "scenes", ["4", "12"], "Scene counts ingested (each by every runner)."
)
_WORKERS = flags.DEFINE_list(
    "workers", ["1", "2"], "Beam DirectRunner worker process counts."
)


def _size(builder_dir: str) -> int:
  return sum(
      os.path.getsize(os.path.join(builder_dir, name))
      for name in os.listdir(builder_dir)
      if ".array_record" in name
  )


def _ingest(source, data_config, data_dir, beam_options):
  start = time.perf_counter()
  samples = tfds_builders.build_sample_records(
      source, data_config, data_dir, beam_options=beam_options
  )
  scenes = tfds_builders.build_scene_records(
      source, data_config, data_dir, beam_options=beam_options
  )
  return samples, scenes, time.perf_counter() - start


def main(argv):
  del argv
  from apache_beam.options import pipeline_options  # pylint: disable=g-import-not-at-top

  load = os.getloadavg()
  print(
      f"load: {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} on "
      f"{os.cpu_count()} cores"
  )
  config = base.get_config()
  runs = [("one process", None)] + [
      (
          f"beam, {w} worker(s)",
          pipeline_options.PipelineOptions(
              [
                  "--runner=DirectRunner",
                  f"--direct_num_workers={w}",
                  "--direct_running_mode=multi_processing",
              ]
          ),
      )
      for w in _WORKERS.value
  ]
  counts = sorted(int(c) for c in _SCENES.value)
  with tempfile.TemporaryDirectory() as root:
    for name, options in runs:
      timed = []
      for count in counts:
        source = _source(config, count)
        sample_dir, scene_dir, seconds = _ingest(
            source,
            config.data,
            os.path.join(root, f"{len(os.listdir(root))}"),
            options,
        )
        num = len(tfds_builders.open_samples(sample_dir))
        timed.append((num, seconds))
        print(
            f"{name:20s} {num:5d} samples + {count:3d} scene logs in "
            f"{seconds:6.1f} s = {num / seconds:5.0f} samples/s"
        )
      if len(timed) > 1:
        (n0, t0), (n1, t1) = timed[0], timed[-1]
        rate = (
            f"{(n1 - n0) / (t1 - t0):5.0f} samples/s"
            if t1 - t0 > 1.0
            else "n/a (the two took equally long: fixed costs dominate)"
        )
        print(
            f"{name:20s} marginal ({counts[0]} -> {counts[-1]} scenes): "
            f"{rate}"
        )
    sample_bytes, scene_bytes = _size(sample_dir), _size(scene_dir)
  per_sample = sample_bytes / num
  frames_per_scene = num / counts[-1]
  per_hour = (
      per_sample * structs.FRAMES_PER_HOUR
      + scene_bytes / counts[-1] * structs.FRAMES_PER_HOUR / frames_per_scene
  )
  print(
      f"disk: {per_sample / 1024:.1f} KiB/sample, "
      f"{scene_bytes / counts[-1] / 1024:.0f} KiB/scene log; "
      f"{per_hour / 2**30:.2f} GiB per hour of driving (samples at every "
      f"frame + scene logs), {1000 * per_hour / 2**40:.2f} TiB per 1,000 h"
  )


def _source(config, count: int):
  if os.path.isdir(bench_records.REAL_ZARR):
    return bench_records.RepeatedSource(
        datasets.open_scene_source(bench_records.REAL_ZARR, config), count
    )
  return bench_records.FactorySource(config.data, count)


if __name__ == "__main__":
  app.run(main)
