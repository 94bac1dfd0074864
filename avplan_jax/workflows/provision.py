"""Making sure the data a config needs exists, and handing it out as batches.

This is the one place that turns `config.data` into things the trainer and the
evaluator consume:

  scene source (L5 zarr on disk; synthetic generated on the spot if missing)
    -> TFDS array_record records (per-frame samples, per-scene logs; built once,
       keyed by source and config, reused afterwards)
    -> host batch loaders (shuffled training batches; padded, masked evaluation
       batches; batches of scene logs for closed-loop rollouts; `data.loader`,
       through Grain).

Splits: "train" and "val", each a synthetic world of its own seed (`world_seed`:
one for all run seeds, or per run seed, `data.world_seeds`). The fine-tuning set
is the first `finetune.train_fraction` of the training scenes at AV-grade
quality; synthetic scenes are generated per (seed, scene index), so the
fine-tuning set of a 10x dataset is exactly the 1x dataset of the same world.
"""

from __future__ import annotations

import math
import os
import shutil
from typing import Iterator

import numpy as np

from avplan_jax.data import claims
from avplan_jax.data import datasets
from avplan_jax.data import folders
from avplan_jax.data import loader as loader_lib
from avplan_jax.data import structs
from avplan_jax.data import tfds_builders
from avplan_jax.synthetic import counter_random

SPLITS = ("train", "val")
WORLD_SEED_MODES = ("shared", "per_run")
# Per-run world seeds are below 2**31: the generator keys some draws on a
# seed's low 32 bits only (synthetic/simulation/population.py,
# synthetic/perception/perception.py), so larger seeds that differ above them
# would share those draws.
_WORLD_INDEX_BITS = 30  # world seed = 2 x index + role bit
_TRAIN_STREAM = 0x747261696E  # "train"
_VAL_STREAM = 0x76616C  # "val"
# Odd, so index = offset + step x run seed (mod 2**30) is a bijection of the
# run seed: two run seeds less than 2**30 apart never share a training world.
_RUN_SEED_STEP = 0x2545F491


def _stream_offset(base_seed: int, stream: int) -> int:
  return int(
      counter_random.hash_keys(base_seed, stream)
      % np.uint64(2**_WORLD_INDEX_BITS)
  )


def world_seed(config, split: str) -> int:
  """The seed of the synthetic world of `split` ("train" or "val").

  `config.data.world_seeds`:
    "shared": train `synthetic_seed`, val `synthetic_seed + 1` for every run
      seed (the first edition; so seed k + 1's world, were it per run).
    "per_run": from (synthetic_seed, role, config.seed) in two disjoint
      streams: training worlds are even, 2 x (hash(base, train) + step x
      config.seed mod 2**30), so each run seed its own; the validation world
      is odd, 2 x (hash(base, val) mod 2**30) + 1, the same for every run seed
      (scenes stay paired across the cells and seeds of a sweep) and never a
      training world.
  ValueError names the field for another mode or split.
  """
  if split not in SPLITS:
    raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
  data = config.data
  base_seed = int(data.synthetic_seed)
  if data.world_seeds == "shared":
    return base_seed if split == "train" else base_seed + 1
  if data.world_seeds != "per_run":
    raise ValueError(
        f"config.data.world_seeds={data.world_seeds!r}: expected one of "
        f"{WORLD_SEED_MODES}"
    )
  if split == "val":
    return 2 * _stream_offset(base_seed, _VAL_STREAM) + 1
  index = (
      _stream_offset(base_seed, _TRAIN_STREAM)
      + _RUN_SEED_STEP * int(config.seed)
  ) % 2**_WORLD_INDEX_BITS
  return 2 * index


def _split_hours(data_config, split: str) -> float:
  return data_config.train_hours if split == "train" else data_config.val_hours


def synthetic_dir(config, split: str) -> str:
  """Where the synthetic dataset of `split` lives under `data.root`
  (`synthetic/<split>_<hours>h_seed<world seed>`, one folder per world)."""
  hours = _split_hours(config.data, split)
  return os.path.join(
      config.data.root,
      "synthetic",
      f"{split}_{hours:g}h_seed{world_seed(config, split)}",
  )


# Disk per hour of synthetic driving at the base config's sample settings
# (configs/base.py: frame_stride 1, 64 agents, 96 lanes), measured with
# `python -m benchmarks.bench_disk --config configs/base.py --hours=0.1`
# (15 scenes): the generated scenes, their sample records (per kept frame,
# so divided by data.frame_stride) and their scene records.
MIB = 2**20
SCENE_BYTES_PER_HOUR = 44 * MIB
SAMPLE_RECORD_BYTES_PER_HOUR = 944 * MIB
SCENE_RECORD_BYTES_PER_HOUR = 27 * MIB


def bytes_per_hour(data_config) -> float:
  """Estimated disk of one hour of synthetic driving with its records."""
  return (
      SCENE_BYTES_PER_HOUR
      + SCENE_RECORD_BYTES_PER_HOUR
      + SAMPLE_RECORD_BYTES_PER_HOUR / max(data_config.frame_stride, 1)
  )


def missing_data_bytes(config) -> float:
  """Estimated bytes still to be written under data.root: the synthetic splits
  of `config` not generated yet, with their records (0 for L5 sources)."""
  if config.data.source != "synthetic":
    return 0.0
  hours = sum(
      _split_hours(config.data, split)
      for split in SPLITS
      if not os.path.isdir(synthetic_dir(config, split))
  )
  return hours * bytes_per_hour(config.data)


def _existing_parent(path: str) -> str:
  path = os.path.abspath(path)
  while not os.path.exists(path):
    path = os.path.dirname(path)
  return path


def check_disk_space(config) -> None:
  """Raises OSError, before anything is written, when the data still to be made
  cannot be written under `data.root` or would not fit on its disk."""
  data_config = config.data
  needed = missing_data_bytes(config)
  if needed <= 0:
    return  # a read-only data.root of finished data is fine
  # Else the free space of a folder that takes no files (e.g. under /proc,
  # "0.0 GiB free") would be reported as a full disk.
  folders.check_writable(data_config.root, "config.data.root")
  free = shutil.disk_usage(_existing_parent(data_config.root)).free
  if needed > free:
    gib = 2**30
    raise OSError(
        f"not enough disk for the data of this run under config.data.root="
        f"{data_config.root}: it needs about {needed / gib:.1f} GiB "
        f"({bytes_per_hour(data_config) / gib:.2f} GiB per hour of driving at "
        f"frame_stride={data_config.frame_stride}), {free / gib:.1f} GiB are "
        f"free; free some space or set --config.data.root to a larger disk"
    )


def code_generator_version() -> int:
  """The synthetic generator version this code makes worlds of."""
  from avplan_jax.synthetic.dataset import generate  # heavy; only for synthetic sources

  return int(generate.GENERATOR_VERSION)


def check_generator_version(config) -> None:
  """Raises ValueError, in one line, when a synthetic config asks for worlds
  of a generator version this code does not make (a config or row of older
  code: `config.data.synthetic_generator_version`)."""
  if config.data.source != "synthetic":
    return
  asked, made = (
      int(config.data.synthetic_generator_version),
      code_generator_version(),
  )
  if asked != made:
    raise ValueError(
        f"config.data.synthetic_generator_version={asked} (a config or run "
        f"of older code), but this code makes synthetic worlds of generator "
        f"version {made} only: give --config.data.synthetic_generator_version"
        f"={made} to use them, or run the code that made it"
    )


def dataset_path(config, split: str) -> str:
  """Path of the L5-layout dataset of `split`; generates synthetic data if needed.

  Raises:
    ValueError: unknown split or source, or an L5 source without its path.
  """
  if split not in SPLITS:
    raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
  data = config.data
  if data.source == "l5":
    path = data.train_path if split == "train" else data.val_path
    if not path:
      raise ValueError(
          f"config.data.source='l5' needs config.data.{split}_path "
          f"(an L5 .zarr or its folder)"
      )
    return path
  if data.source != "synthetic":
    raise ValueError(
        f"config.data.source={data.source!r}: expected 'synthetic' " f"or 'l5'"
    )
  check_generator_version(config)
  hours, seed = _split_hours(data, split), world_seed(config, split)
  out = synthetic_dir(config, split)
  # Both splits and their records, before the first is generated.
  check_disk_space(config)
  from avplan_jax.synthetic.dataset import generate  # heavy; only for synthetic sources

  # Jobs sharing data.root generate a split once: the others wait for the
  # claim, then reuse the finished folder.
  with claims.exclusive(out, f"the synthetic {split} split"):
    generate.generate_dataset(
        out, hours=hours, seed=seed
    )  # reuses a finished one
  return out


class SceneSubset:
  """The first `num_scenes` scenes of a source (the fine-tuning set)."""

  def __init__(self, source, num_scenes: int):
    if not 0 < num_scenes <= source.num_scenes:
      raise ValueError(
          f"{source.path}: cannot take {num_scenes} of "
          f"{source.num_scenes} scenes"
      )
    self._source = source
    self.dataset = source.dataset
    self.path = source.path
    self.road_map = source.road_map
    self.num_scenes = num_scenes
    self.fingerprint = (
        f"{tfds_builders.path_digest(source.path)}" f":first{num_scenes}"
    )

  def read_scene(self, index: int) -> structs.SceneLog:
    if not 0 <= index < self.num_scenes:
      raise IndexError(f"scene {index} outside the first {self.num_scenes}")
    return self._source.read_scene(index)


def finetune_scene_count(num_scenes: int, fraction: float) -> int:
  """Scenes in the fine-tuning set: ceil(fraction * num_scenes), at least 1."""
  if not 0.0 < fraction <= 1.0:
    raise ValueError(
        f"config.finetune.train_fraction={fraction} must be in (0, 1]"
    )
  return max(1, min(num_scenes, math.ceil(fraction * num_scenes - 1e-9)))


def scene_source(config, split: str, finetune: bool = False):
  """The `datasets.SceneSource` of a split (the fine-tuning subset if asked)."""
  source = datasets.open_scene_source(dataset_path(config, split), config)
  if finetune:
    count = finetune_scene_count(
        source.num_scenes, config.finetune.train_fraction
    )
    source = SceneSubset(source, count)
  return source


def source_hours(source) -> float:
  """Hours of driving in a source's scenes (stored frames / 36,000)."""
  frames = 0
  for index in range(source.num_scenes):
    start, stop = source.dataset.scene_frame_range(index)
    frames += stop - start
  return frames / structs.FRAMES_PER_HOUR


class TrainingBatches:
  """The trainer's batch source (`avplan_jax.train.batch_source.BatchSource`)."""

  def __init__(self, loader: loader_lib.BatchLoader):
    self.loader = loader
    self.steps_per_epoch = loader.steps_per_epoch
    self.phase_iterator = loader.phase_iterator  # resumable phases

  def __call__(self, epoch: int) -> Iterator[structs.Sample]:
    for batch in self.loader.epoch(epoch):
      yield batch.data


def training_batches(config, finetune: bool = False) -> TrainingBatches:
  """Shuffled fixed-shape training batches (the fine-tuning set if asked)."""
  source = scene_source(config, "train", finetune=finetune)
  records = tfds_builders.open_samples(
      tfds_builders.build_sample_records(source, config.data)
  )
  return TrainingBatches(loader_lib.train_loader(records, config))


def validation_batches(config) -> loader_lib.BatchLoader:
  """Every validation sample once, in order, in padded and masked batches."""
  records = tfds_builders.open_samples(
      tfds_builders.build_sample_records(
          scene_source(config, "val"), config.data
      )
  )
  return loader_lib.eval_loader(records, config)


def validation_scenes(config) -> loader_lib.BatchLoader:
  """Batches of validation scene logs for closed-loop rollouts (padded, masked)."""
  records = tfds_builders.open_scenes(
      tfds_builders.build_scene_records(
          scene_source(config, "val"), config.data
      )
  )
  return loader_lib.scene_loader(records, config)
