"""Beam ingest: its records are the single-process build's (same examples in
the same order and shards, same metadata).

Skipped where apache-beam (the `beam` extra) is not installed.
"""

import glob
import json
import os

import pytest

beam_options = pytest.importorskip("apache_beam.options.pipeline_options")

# pylint: disable=g-import-not-at-top,wrong-import-position
from array_record.python import array_record_module
from tensorflow_datasets.proto import tf_example_pb2

from avplan_jax.data import datasets
from avplan_jax.data import tfds_builders
from tests import shared_data
from tests import scene_records

_MULTI_PROCESS = [
    "--runner=DirectRunner",
    "--direct_num_workers=2",
    "--direct_running_mode=multi_processing",
]


def _canonical(serialized: bytes) -> bytes:
  """A record's tf.Example with its feature map in key order.

  Protobuf writes map entries in an order that changes from one process to the
  next (even the single-process build is not byte-stable across runs), so
  records are compared in this canonical form.
  """
  example = tf_example_pb2.Example.FromString(serialized)
  return example.SerializeToString(deterministic=True)


def _raw_records(builder_dir):
  """{shard file name: [canonical record, ...]} of a record dataset."""
  out = {}
  for path in sorted(glob.glob(os.path.join(builder_dir, "*.array_record*"))):
    reader = array_record_module.ArrayRecordReader(path)
    out[os.path.basename(path)] = [_canonical(r) for r in reader.read_all()]
    reader.close()
  return out


def _info(builder_dir):
  """(metadata.json, the split's shard lengths and bytes) of a record dataset."""
  with open(os.path.join(builder_dir, "metadata.json")) as f:
    metadata = json.load(f)
  with open(os.path.join(builder_dir, "dataset_info.json")) as f:
    (split,) = json.load(f)["splits"]
  return metadata, split["shardLengths"], split["numBytes"]


def _assert_same_build(one, other):
  assert os.path.basename(one) == os.path.basename(other)  # same version
  assert os.path.basename(os.path.dirname(one)) == os.path.basename(
      os.path.dirname(other)
  )  # same record key
  raw_one, raw_other = _raw_records(one), _raw_records(other)
  assert raw_one and raw_one == raw_other
  assert _info(one) == _info(other)


@pytest.mark.parametrize("workers", ["in_memory", "multi_processing"])
def test_beam_build_writes_the_single_process_records(tmp_path, workers):
  source = scene_records.ListSource(scene_records.straight_scenes())
  config = scene_records.data_config(skip_incomplete_future=True)
  options = beam_options.PipelineOptions(
      _MULTI_PROCESS
      if workers == "multi_processing"
      else ["--runner=DirectRunner"]
  )
  single = tfds_builders.build_sample_records(
      source, config, str(tmp_path / "single")
  )
  beamed = tfds_builders.build_sample_records(
      source, config, str(tmp_path / "beam"), beam_options=options
  )
  _assert_same_build(single, beamed)
  counts = tfds_builders.open_samples(beamed).metadata
  assert counts["num_samples"] == len(tfds_builders.open_samples(single))
  assert counts["skipped_incomplete_future"] > 0  # the count travelled too
  if workers == "in_memory":
    scenes_single = tfds_builders.build_scene_records(
        source, config, str(tmp_path / "single")
    )
    scenes_beamed = tfds_builders.build_scene_records(
        source, config, str(tmp_path / "beam"), beam_options=options
    )
    _assert_same_build(scenes_single, scenes_beamed)


def test_beam_build_of_the_real_l5_scene(tmp_path):
  if not shared_data.has_l5_sample():
    pytest.skip(shared_data.ABSENT)
  config = scene_records.real_l5_config()
  source = datasets.open_scene_source(str(shared_data.L5_SAMPLE_ZARR), config)
  single = tfds_builders.build_sample_records(
      source, config.data, str(tmp_path / "single")
  )
  beamed = tfds_builders.build_sample_records(
      source,
      config.data,
      str(tmp_path / "beam"),
      beam_options=beam_options.PipelineOptions(_MULTI_PROCESS),
  )
  _assert_same_build(single, beamed)
