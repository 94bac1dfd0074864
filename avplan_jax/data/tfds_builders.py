"""TFDS datasets (array_record, no TensorFlow) of per-frame samples and scene logs.

Two record kinds, one builder class each:

* `SampleRecords`: one `structs.Sample` per kept frame (compact vectors: agents,
  ego, map elements near the ego; never images), cut by `samples_at_frames`
  vmapped over all frames of a scene. Training and open-loop evaluation read these.
* `SceneRecords`: one `structs.SceneLog` per scene, for closed-loop rollouts.

tfds writes into an `incomplete.*` folder and renames it when the split is
complete, so an interrupted build never looks complete; the next call starts over.

Layout: `{data_dir}/{sample_records|scene_records}/{hash}/{version}/`, one split,
`SPLIT`, records in (scene, frame) order. Read them back with `open_samples` /
`open_scenes`, which decode to the data-model structs.

Records are keyed by everything that changes them (`record_key`), so a changed
config or source never reuses stale records.

A build writes `checksums.json`; every open verifies it (`RecordSource`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging as python_logging
import os
from typing import Any, Iterator, Protocol

from absl import logging
import numpy as np
import tensorflow_datasets as tfds
from tensorflow_datasets.core import shuffle as tfds_shuffle
import tqdm

from avplan_jax.data import claims
from avplan_jax.data import integrity
from avplan_jax.data import l5_zarr
from avplan_jax.data import record_codec
from avplan_jax.data import record_examples
from avplan_jax.data import samples as samples_lib
from avplan_jax.data import structs

SPLIT = "full"  # the single split of every record dataset
KEY_HASH_LENGTH = 12  # hex digits of the record key in the config name
# Zarr metadata files: hashed by content (everything else by name and size).
_ZARR_METADATA_FILES = (".zarray", ".zattrs", ".zgroup", ".zmetadata")


class _QuietCustomConfigWarning(python_logging.Filter):
  """Drops tfds' "Using custom data configuration" warning.

  Every record dataset here has its own BuilderConfig named by its key, by design;
  tfds warns about that on every build and open with the whole key as text.
  """

  def filter(self, record: python_logging.LogRecord) -> bool:
    return "Using custom data configuration" not in record.getMessage()


python_logging.getLogger("absl").addFilter(_QuietCustomConfigWarning())


class SceneReader(Protocol):
  """The part of `datasets.SceneSource` that the builders use.

  A source that is not backed by files (e.g. scenes made in memory) must also
  have a `fingerprint` str attribute that changes whenever its scenes change.
  """

  path: str
  num_scenes: int

  def read_scene(self, index: int) -> structs.SceneLog:
    ...


# ------------------------------------------------------------------- settings


@dataclasses.dataclass(frozen=True)
class SceneRecordSettings:
  """What changes scene records: the scene reader's options, all of them.

  Keying on the reader's own options (rather than a list kept here) means a field
  the reader starts to read later changes the key too.
  """

  read_options: l5_zarr.SceneReadOptions

  @classmethod
  def from_config(cls, data_config) -> "SceneRecordSettings":
    return cls(read_options=l5_zarr.SceneReadOptions.from_config(data_config))

  @property
  def sizes(self) -> record_codec.SceneSizes:
    return record_codec.SceneSizes.from_config(self.read_options)

  def to_json(self) -> dict[str, Any]:
    return dataclasses.asdict(self.read_options)


@dataclasses.dataclass(frozen=True)
class SampleRecordSettings:
  """Config fields that change sample records.

  Attributes:
    scene: settings of the scenes the samples are cut from.
    shape: static sample sizes.
    frame_stride: keep frames 0, k, 2k, ... of each scene.
    skip_incomplete_future: drop frames with fewer than T future frames. Off by
      default: the loss and ADE are masked by `ego_future_valid`, and the study
      counts training data in frames, so every frame is kept.
  """

  scene: SceneRecordSettings
  shape: samples_lib.SampleShape
  frame_stride: int
  skip_incomplete_future: bool

  @classmethod
  def from_config(cls, data_config) -> "SampleRecordSettings":
    if data_config.frame_stride < 1:
      raise ValueError(
          f"config.data.frame_stride must be >= 1, got "
          f"{data_config.frame_stride}"
      )
    return cls(
        scene=SceneRecordSettings.from_config(data_config),
        shape=samples_lib.SampleShape.from_config(data_config),
        frame_stride=int(data_config.frame_stride),
        skip_incomplete_future=bool(data_config.skip_incomplete_future),
    )

  def to_json(self) -> dict[str, Any]:
    return {
        "scene": self.scene.to_json(),
        "shape": self.shape._asdict(),
        "frame_stride": self.frame_stride,
        "skip_incomplete_future": self.skip_incomplete_future,
    }


# ---------------------------------------------------------------- record keys


def _digest_update(hasher, value) -> None:
  """Feeds a nested value (dataclasses, containers, arrays, scalars) to hasher."""
  if dataclasses.is_dataclass(value):
    hasher.update(type(value).__name__.encode())
    for field in dataclasses.fields(value):
      hasher.update(field.name.encode())
      _digest_update(hasher, getattr(value, field.name))
  elif isinstance(value, np.ndarray):
    hasher.update(f"{value.dtype.str}{value.shape}".encode())
    hasher.update(np.ascontiguousarray(value).tobytes())
  elif isinstance(value, dict):
    hasher.update(f"dict{len(value)}".encode())
    for key in sorted(value, key=repr):
      _digest_update(hasher, key)
      _digest_update(hasher, value[key])
  elif isinstance(value, (list, tuple)):
    hasher.update(f"seq{len(value)}".encode())
    for item in value:
      _digest_update(hasher, item)
  else:
    hasher.update(repr(value).encode())


def value_digest(value) -> str:
  """sha256 hex digest of a nested value (e.g. a `RoadMap`), by content."""
  hasher = hashlib.sha256()
  _digest_update(hasher, value)
  return hasher.hexdigest()


def path_digest(path: str) -> str:
  """sha256 hex digest of a zarr store on disk: metadata by content, chunks by size.

  Chunk sizes (compressed) change with the data, and stat-ing them is cheap even
  for the full L5 set; reading every chunk would not be.

  Raises:
    FileNotFoundError: naming the path, when it does not exist.
  """
  if not os.path.exists(path):
    raise FileNotFoundError(
        f"scene source path {path!r} does not exist; a source without files must "
        f"have a `fingerprint` attribute"
    )
  hasher = hashlib.sha256()
  if os.path.isfile(path):
    hasher.update(f"file {os.path.getsize(path)}".encode())
    return hasher.hexdigest()
  for root, dirs, files in os.walk(path):
    dirs.sort()  # os.walk visits in this order
    for name in sorted(files):
      full = os.path.join(root, name)
      relative = os.path.relpath(full, path)
      hasher.update(relative.encode())
      if name in _ZARR_METADATA_FILES:
        with open(full, "rb") as f:
          hasher.update(f.read())
      else:
        hasher.update(str(os.path.getsize(full)).encode())
  return hasher.hexdigest()


def source_fingerprint(source: SceneReader) -> dict[str, Any]:
  """What identifies a source's content: path, on-disk digest, road map, size."""
  # Files are keyed by absolute path; other locations (URLs, memory) as given.
  path = (
      os.path.abspath(source.path)
      if os.path.exists(source.path)
      else source.path
  )
  fingerprint = {"path": path, "num_scenes": int(source.num_scenes)}
  own = getattr(source, "fingerprint", None)
  if own is not None:
    fingerprint["content"] = str(own)
  else:
    fingerprint["content"] = path_digest(source.path)
  road_map = getattr(source, "road_map", None)
  if road_map is not None:
    fingerprint["road_map"] = value_digest(road_map)
  return fingerprint


def record_key(kind: str, source: SceneReader, settings) -> dict[str, Any]:
  """Everything that changes the records of `kind` built from `source`.

  Records are keyed: a builder's config name is a short hash of everything that
  changes its records (record kind, codec version, the source path with a digest
  of its zarr metadata and chunk sizes, the road map, the scene reader's options
  and the sample settings below), so a changed config or source never reuses
  stale records, and an unchanged one reuses the existing build without reading
  a single scene. The full key is stored in the dataset's `metadata.json`
  (`record_key`) for inspection.
  """
  return {
      "kind": kind,
      "codec_version": record_codec.CODEC_VERSION,
      "source": source_fingerprint(source),
      "settings": settings.to_json(),
  }


def key_name(key: dict[str, Any]) -> str:
  """Short stable hash of a record key, used as the tfds config name."""
  text = json.dumps(key, sort_keys=True)
  return hashlib.sha256(text.encode()).hexdigest()[:KEY_HASH_LENGTH]


# ------------------------------------------------------------------- builders


class _RecordBuilder(tfds.core.GeneratorBasedBuilder):
  """A record dataset keyed by (source, settings); subclasses write one kind.

  With `beam=True` the examples come from an Apache Beam pipeline
  (`beam_ingest.scene_examples`), which TFDS runs on the runner its
  `DownloadConfig.beam_options` name and writes in the same key order; the
  records are the single-process path's.
  """

  VERSION = tfds.core.Version("1.0.0")
  RELEASE_NOTES = {"1.0.0": "First record layout."}
  KIND = ""

  def __init__(
      self,
      *,
      source: SceneReader,
      settings,
      data_dir: str,
      beam: bool = False,
      **kwargs,
  ):
    self._source = source
    self._settings = settings
    self._beam = beam
    self._key = record_key(self.KIND, source, settings)
    config = tfds.core.BuilderConfig(
        name=key_name(self._key),
        description=json.dumps(self._key, sort_keys=True),
    )
    super().__init__(
        data_dir=data_dir, config=config, file_format="array_record", **kwargs
    )

  def _spec(self):
    """Record spec struct (`record_codec.LeafSpec` leaves)."""
    raise NotImplementedError

  def _info(self) -> tfds.core.DatasetInfo:
    return tfds.core.DatasetInfo(
        builder=self,
        description=f"avplan_jax {self.KIND} records.",
        features=record_codec.features(self._spec()),
        disable_shuffling=True,  # (scene, frame) order; loaders shuffle
        metadata=tfds.core.MetadataDict(record_key=self._key),
    )

  def _split_generators(self, dl_manager):
    del dl_manager  # nothing to download
    if self._beam:
      from avplan_jax.data import beam_ingest  # pylint: disable=g-import-not-at-top

      return {
          SPLIT: beam_ingest.scene_examples(
              self.KIND, self._source, self._settings
          )
      }
    return {SPLIT: self._generate_examples()}

  def _process_pipeline_result(self, pipeline_result) -> None:
    from avplan_jax.data import beam_ingest  # pylint: disable=g-import-not-at-top

    self.info.metadata.update(
        beam_ingest.record_counts(self.KIND, pipeline_result)
    )

  def _scenes(self) -> Iterator[tuple[int, structs.SceneLog]]:
    """(position, scene) for every scene of the source, checked against the spec."""
    num_scenes = self._source.num_scenes
    for position in tqdm.trange(
        num_scenes, desc=f"{self.KIND} records", unit="scene"
    ):
      yield position, record_examples.read_checked_scene(
          self._source, self._scene_settings(), position
      )

  def _scene_settings(self) -> SceneRecordSettings:
    raise NotImplementedError

  # tfds prints (to stdout, always) "Downloading and preparing dataset Unknown
  # size ..." before a build and "... downloaded and prepared" after it; nothing
  # is downloaded here and the size is unknown until built, so both lines only
  # mislead. The build's own bar (`_scenes`) says what is happening; these go to
  # the INFO log instead. Errors still raise as before.
  def _log_download_bytes(self) -> None:
    logging.info(
        "building %s records of %s (%d scenes) in %s",
        self.KIND,
        self._source.path,
        self._source.num_scenes,
        self.data_dir,
    )

  def _log_download_done(self) -> None:
    logging.info("built %s records in %s", self.KIND, self.data_dir)


class SampleRecords(_RecordBuilder):
  """Per-frame `Sample` records of a scene source."""

  KIND = record_examples.SAMPLES

  def _scene_settings(self) -> SceneRecordSettings:
    return self._settings.scene

  def _spec(self):
    return record_codec.sample_spec(
        self._settings.scene.sizes, self._settings.shape
    )

  def _generate_examples(self):
    num_samples, skipped = 0, 0
    for position, scene in self._scenes():
      examples, scene_skipped = record_examples.sample_examples(
          scene, position, self._source.num_scenes, self._settings
      )
      skipped += scene_skipped
      num_samples += len(examples)
      yield from examples
    if self._settings.skip_incomplete_future:
      logging.info(
          "%s: skipped %d frames with an incomplete future",
          self._source.path,
          skipped,
      )
    self.info.metadata.update(
        num_samples=num_samples, skipped_incomplete_future=skipped
    )


class SceneRecords(_RecordBuilder):
  """Per-scene `SceneLog` records of a scene source."""

  KIND = record_examples.SCENES

  def _scene_settings(self) -> SceneRecordSettings:
    return self._settings

  def _spec(self):
    return record_codec.scene_spec(self._settings.sizes)

  def _generate_examples(self):
    for position, scene in self._scenes():
      yield record_examples.scene_example(
          scene, position, self._source.num_scenes
      )


# ------------------------------------------------------------ build and open


def records_dir(data_config) -> str:
  """Default root of the record datasets: `{config.data.root}/records`."""
  return os.path.join(data_config.root, "records")


@contextlib.contextmanager
def _without_tfds_bars():
  """tfds' own bars off for the duration of a build.

  Its split, example and shuffle bars nest under ours (cursor-up escape codes
  in logs) and name the 200-character `incomplete.*` temporary path; the scene
  bar of `_RecordBuilder._scenes` is the one bar a build needs. tfds has no
  getter for the setting, so it is turned back on (its default) afterwards.
  """
  tfds.display_progress_bar(False)
  try:
    yield
  finally:
    tfds.display_progress_bar(True)


def shuffle_buffer_bytes() -> int:
  """Bytes of records a build may shuffle in memory: half of this host's RAM.

  tfds' writer sorts a split's records by the hash of their keys. Up to its
  buffer (`tensorflow_datasets.core.shuffle.MAX_MEM_BUFFER_SIZE`, 1 GB by
  default) it does so in memory; beyond, it spills them to bucket files
  through `tf.io.gfile`, which needs TensorFlow, and this project does not
  install it (the 10 h cells of the second edition's quantity sweep, ~3 GB of
  records, stopped there). Both paths write the same order, so a larger buffer
  changes no record. Larger sets build through Beam (`data.beam_ingest`).
  """
  return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2


@contextlib.contextmanager
def _shuffle_in_memory(limit: int, folder: str):
  """tfds' in-memory shuffle buffer at least `limit` bytes while the records
  of `folder` build; a split beyond it is a clear error naming the folder
  instead of TensorFlow's ImportError."""
  before = tfds_shuffle.MAX_MEM_BUFFER_SIZE
  tfds_shuffle.MAX_MEM_BUFFER_SIZE = max(before, limit)
  try:
    yield
  except ModuleNotFoundError as e:
    if e.name is None or not e.name.startswith("tensorflow"):
      raise
    # OSError: a resource of the host, reported as one line (`cli`).
    raise OSError(
        f"{folder}: these records exceed the in-memory shuffle buffer of "
        f"{tfds_shuffle.MAX_MEM_BUFFER_SIZE / 2**30:.1f} GiB (half of this "
        "host's RAM); tfds would spill them through TensorFlow, which is not "
        "installed. Build them with Beam (data.beam_ingest) or on a host with "
        "more memory."
    ) from e
  finally:
    tfds_shuffle.MAX_MEM_BUFFER_SIZE = before


def record_files(info: tfds.core.DatasetInfo) -> list[str]:
  """Names of the record (shard) files of a dataset's split."""
  return list(info.splits[SPLIT].filenames)


def _build(builder: _RecordBuilder, beam_options=None) -> str:
  # Reuses a complete build, else builds it (through Beam given options).
  # Under a claim on the folder: two jobs building the same records at once
  # would both write it; the second now waits and reuses the first's, its
  # checksums included.
  folder = os.fspath(builder.data_dir)
  with claims.exclusive(folder, "these records"):
    built_before = os.path.exists(os.path.join(folder, "dataset_info.json"))
    with (
        _without_tfds_bars(),
        _shuffle_in_memory(shuffle_buffer_bytes(), folder),
    ):
      if beam_options is None:
        builder.download_and_prepare()
      else:
        builder.download_and_prepare(
            download_config=tfds.download.DownloadConfig(
                beam_options=beam_options
            )
        )
    if not built_before:
      # tfds has renamed the finished folder into place; one killed between
      # that and this write has no checksums, which its next open writes
      # (with a warning, as for records built before checksums existed).
      integrity.write_checksums(folder, record_files(builder.info))
  return folder


def _build_records(
    builder_cls: type,
    settings,
    source: SceneReader,
    data_config,
    data_dir: str | None,
    beam_options,
) -> str:
  # One path for both kinds: only the builder class and its settings differ.
  return _build(
      builder_cls(
          source=source,
          settings=settings,
          data_dir=data_dir or records_dir(data_config),
          beam=beam_options is not None,
      ),
      beam_options,
  )


def build_sample_records(
    source: SceneReader,
    data_config,
    data_dir: str | None = None,
    beam_options=None,
) -> str:
  """Builds (or reuses) the sample records of `source`; returns the builder dir.

  `beam_options`: `apache_beam` `PipelineOptions` to build through an Apache
  Beam pipeline on the runner they name (same records, same folder); None
  builds in this process.
  """
  return _build_records(
      SampleRecords,
      SampleRecordSettings.from_config(data_config),
      source,
      data_config,
      data_dir,
      beam_options,
  )


def build_scene_records(
    source: SceneReader,
    data_config,
    data_dir: str | None = None,
    beam_options=None,
) -> str:
  """Builds (or reuses) the scene records of `source`; returns the builder dir.

  `beam_options`: as in `build_sample_records`.
  """
  return _build_records(
      SceneRecords,
      SceneRecordSettings.from_config(data_config),
      source,
      data_config,
      data_dir,
      beam_options,
  )


class RecordSource:
  """Random access to the decoded records of one record dataset.

  Opening checks the record files against the dataset's `checksums.json`
  (`integrity.verify_checksums`: one hash of each file, not per record).

  `source[i]` is an unbatched numpy struct; `read_batch(indices)` stacks several
  (K, ...) using the array_record batched read.
  """

  def __init__(self, builder_dir: str, cls: type, kind: str):
    if not os.path.exists(os.path.join(builder_dir, "dataset_info.json")):
      raise FileNotFoundError(
          f"{builder_dir!r} is not a complete record dataset (no "
          f"dataset_info.json); build it with build_sample_records / "
          f"build_scene_records"
      )
    builder = tfds.builder_from_directory(builder_dir)
    # Before tfds opens the files: array_record reads a damaged file without
    # noticing, or fails deep inside its C++ reader.
    integrity.verify_checksums(builder_dir, record_files(builder.info))
    self.path = builder_dir
    self.metadata = dict(builder.info.metadata or {})
    found = self.metadata.get("record_key", {}).get("kind")
    if found != kind:
      raise ValueError(f"{builder_dir!r} holds {found!r} records, not {kind!r}")
    self._data = builder.as_data_source(split=SPLIT)
    self._cls = cls

  def __len__(self) -> int:
    return len(self._data)

  def _decode(self, record, index):
    return record_codec.from_record(
        self._cls, record, f"record {index} of {self.path}"
    )

  def __getitem__(self, index: int):
    return self._decode(self._data[int(index)], index)

  def read_batch(self, indices) -> Any:
    """Struct with leaves (K, ...) of the records at indices (K,)."""
    indices = [int(i) for i in indices]
    records = self._data.__getitems__(indices)
    return self._decode(
        record_codec.stack(records), f"{indices[0]}.. ({len(indices)} records)"
    )


def open_samples(builder_dir: str) -> RecordSource:
  """Random access to sample records: items are numpy `structs.Sample`s."""
  return RecordSource(builder_dir, structs.Sample, SampleRecords.KIND)


def open_scenes(builder_dir: str) -> RecordSource:
  """Random access to scene records: items are numpy `structs.SceneLog`s."""
  return RecordSource(builder_dir, structs.SceneLog, SceneRecords.KIND)
