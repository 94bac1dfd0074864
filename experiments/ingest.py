r"""Builds the record datasets a config trains and evaluates on, ahead of time.

One machine, in this process (what it writes: `main`):

  python -m experiments.ingest --config configs/base.py \
      --config.data.source=l5 --config.data.train_path=/data/l5/train.zarr \
      --config.data.val_path=/data/l5/validate.zarr

One machine, Apache Beam with 8 worker processes (`pip install -e .[beam]`):

  python -m experiments.ingest --config ... --beam_options="--runner=DirectRunner \
      --direct_num_workers=8 --direct_running_mode=multi_processing"

A cluster, e.g. Flink: the same pipeline with the runner's options; workers run
a container image with this package installed and mount the zarr and
--config.data.root at the same paths (`_pipeline_options`):

  python -m experiments.ingest --config ... --config.data.root=/shared/avplan \
      --beam_options="--runner=FlinkRunner --flink_master=HOST:8081 \
      --environment_type=DOCKER --sdk_container_image=IMAGE"
"""

import shlex
import time

from absl import flags
from ml_collections import config_flags

from avplan_jax import cli
from avplan_jax.workflows import provision
from avplan_jax.data import tfds_builders

_CONFIG = config_flags.DEFINE_config_file(
    "config", None, "Config file (configs/...py[:PRESET]).", lock_config=True
)
_BEAM_OPTIONS = flags.DEFINE_string(
    "beam_options",
    None,
    "Apache Beam pipeline options (one string, as on a command line); build "
    "through Beam on the runner they name. Unset: build in this process.",
)
flags.mark_flags_as_required(["config"])


def _pipeline_options(text):
  """Beam `PipelineOptions` from the --beam_options text (None: none given).

  Any runner's options are passed the same way (SparkRunner takes its own as
  FlinkRunner does).
  """
  if text is None:
    return None
  from apache_beam.options import pipeline_options  # pylint: disable=g-import-not-at-top

  return pipeline_options.PipelineOptions(shlex.split(text))


def main(argv):
  """Builds the config's record datasets.

  Writes what `workflows.provision` would build on first use (sample records of
  the training and validation sets, scene logs of the validation set, and the
  fine-tuning subset's samples if config.finetune.enabled), into the same keyed
  folders, so training then reuses them without reading a scene. A set already
  built is reused here too.
  """
  if len(argv) > 1:
    raise ValueError(f"unexpected arguments: {argv[1:]}")
  config = _CONFIG.value
  options = _pipeline_options(_BEAM_OPTIONS.value)
  jobs = [
      ("train samples", "train", False, tfds_builders.build_sample_records),
      ("val samples", "val", False, tfds_builders.build_sample_records),
      ("val scene logs", "val", False, tfds_builders.build_scene_records),
  ]
  if config.finetune.enabled:
    jobs.append(
        (
            "fine-tuning samples",
            "train",
            True,
            tfds_builders.build_sample_records,
        )
    )
  for name, split, finetune, build in jobs:
    start = time.perf_counter()
    source = provision.scene_source(config, split, finetune=finetune)
    where = build(source, config.data, beam_options=options)
    print(f"{name:20s} {where} ({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
  cli.run(main)
