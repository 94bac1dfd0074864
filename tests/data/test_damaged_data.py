"""Damaged datasets on disk: each kind of damage is one clear line, never a crash.

L5 zarrs (the real sample scene copied, or small `l5_store_factory` stores) and
scene records are damaged on disk, then read by the reader, the commands or
`validate`. Reads that could crash the process inside blosc (a truncated chunk,
changed bytes) run in a subprocess, which must exit 1 with a one-line error.
"""

import os
import shutil
import subprocess
import sys

import numcodecs
import numpy as np
import pytest

from avplan_jax.data import integrity
from avplan_jax.data import l5_format
from avplan_jax.data import l5_zarr
from avplan_jax.data import structs
from avplan_jax.data import tfds_builders
from avplan_jax.data import validate
from tests import l5_store_factory as factory
from tests import scene_records
from tests import shared_data

REPO_ROOT = os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
)
REAL_ZARR = shared_data.L5_SAMPLE_ZARR
needs_real_scene = shared_data.needs_l5_sample
_HINT = "(--verbosity=1 shows the traceback)"


def _run(*args):
  """`python -m ARGS` from the repository root."""
  return subprocess.run(
      [sys.executable, "-m", *args],
      capture_output=True,
      text=True,
      cwd=REPO_ROOT,
      timeout=240,
  )


def _error_line(done) -> str:
  """The one error line of a command that must fail with status 1."""
  output = done.stdout + done.stderr
  assert done.returncode == 1, output  # not -11: no segmentation fault
  assert "Traceback" not in output, output
  lines = [l for l in done.stderr.splitlines() if l.strip() and l != _HINT]
  assert len(lines) == 1, output
  return lines[0]


def _problems(done) -> list[str]:
  """stdout lines of `validate_data` exiting 1 (one per problem)."""
  assert done.returncode == 1, done.stdout + done.stderr
  assert "Traceback" not in done.stdout + done.stderr
  return done.stdout.splitlines()


@pytest.fixture
def real_copy(tmp_path):
  """A writable copy of the real sample scene, in a folder of its own."""
  if not REAL_ZARR.is_dir():
    pytest.skip(shared_data.ABSENT)
  folder = tmp_path / "real"
  shutil.copytree(REAL_ZARR, folder / "scene.zarr")
  for root, _, files in os.walk(folder):
    for name in files:
      os.chmod(os.path.join(root, name), 0o644)
  return folder


def _small_store(tmp_path, records=None, **write):
  return factory.write_store(
      tmp_path / "d.zarr",
      records or factory.scene_records(frames_per_scene=(3, 3)),
      **write,
  )


def _only_problem(path) -> str:
  problems, _ = validate.validate_path(str(path))
  assert len(problems) == 1, problems
  return problems[0]


# ------------------------------------------------------------------ L5 zarr


def test_truncated_chunk_is_one_line_from_render_and_validate(real_copy):
  chunk = real_copy / "scene.zarr" / "agents" / "0"
  chunk.write_bytes(chunk.read_bytes()[:5000])  # crashed blosc before
  line = _error_line(
      _run(
          "experiments.render_scene",
          f"--data={real_copy}",
          f"--out={real_copy / 'scene.png'}",
      )
  )
  assert "scene.zarr: array 'agents' chunk 0 (key 'agents/0'" in line
  assert "the file has 5000 bytes, its blosc header says 566604" in line
  assert line.endswith("(while reading scene 0)")
  (problem,) = _problems(_run("experiments.validate_data", str(real_copy)))
  assert "key 'agents/0'" in problem and "truncated" in problem


def test_flipped_bytes_that_break_the_blosc_stream(real_copy):
  chunk = real_copy / "scene.zarr" / "agents" / "0"
  data = bytearray(chunk.read_bytes())
  middle = len(data) // 2
  data[middle : middle + 400] = bytes(b ^ 0xFF for b in data[middle:][:400])
  chunk.write_bytes(bytes(data))
  (problem,) = _problems(
      _run("experiments.validate_data", str(real_copy / "scene.zarr"))
  )
  assert "array 'agents' chunk 0 (key 'agents/0'" in problem
  assert "blosc decompression" in problem


def test_flipped_exponent_bit_that_decodes_is_caught_by_its_range(tmp_path):
  # A bit flip that blosc decodes without error: decode, flip, encode again.
  path = _small_store(tmp_path)
  chunk = tmp_path / "d.zarr" / "agents" / "0"
  codec = numcodecs.Blosc(
      cname="lz4", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE
  )
  rows = np.frombuffer(codec.decode(chunk.read_bytes()), l5_format.AGENT_DTYPE)
  rows = rows.copy()
  bits = rows["label_probabilities"].view(np.uint32)
  bits[7, structs.L5_LABEL_INDEX["PEDESTRIAN"]] ^= 1 << 30  # 0.0 -> 2.0
  chunk.write_bytes(codec.encode(rows))
  with pytest.raises(
      l5_zarr.DamagedChunkError,
      match=r"array 'agents' chunk 0 \(key 'agents/0', row 7\) is corrupt: "
      r"field 'label_probabilities'.*outside \[0, 1\].*while reading scene 1",
  ):
    l5_zarr.L5ZarrDataset(path, factory.read_options()).read_scene(1)


def test_missing_chunk(tmp_path):
  path = _small_store(tmp_path, chunks={"agents": 4})
  (tmp_path / "d.zarr" / "agents" / "2").unlink()
  with pytest.raises(
      l5_zarr.DamagedChunkError,
      match=r"array 'agents' chunk 2 \(key 'agents/2', rows 8..11\) is "
      r"missing \(while reading scene 1\)",
  ):
    l5_zarr.L5ZarrDataset(path, factory.read_options()).read_scene(1)
  assert "key 'agents/2'" in _only_problem(path)


def test_chunk_of_another_size_is_caught_by_its_header(tmp_path):
  path = _small_store(tmp_path, chunks={"frames": 2})
  codec = numcodecs.Blosc(
      cname="lz4", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE
  )
  (tmp_path / "d.zarr" / "frames" / "1").write_bytes(
      codec.encode(np.zeros(3, l5_format.FRAME_DTYPE))  # a 3-row chunk
  )
  with pytest.raises(
      l5_zarr.DamagedChunkError,
      match=r"key 'frames/1'.*decodes to 408 bytes, the array's chunks hold "
      r"272",
  ):
    l5_zarr.L5ZarrDataset(path, factory.read_options()).read_scene(0)


def test_wrong_dtype(tmp_path):
  wrong = np.dtype(
      [
          (name, np.float64 if name == "yaw" else dtype)
          for name, (dtype, _) in l5_format.AGENT_DTYPE.fields.items()
      ]
  )
  path = _small_store(tmp_path, dtypes={"agents": wrong})
  assert (
      "array 'agents' field 'yaw': expected dtype float32, found float64"
      in (_only_problem(path))
  )


def test_empty_frames_array(tmp_path):
  records = factory.scene_records(frames_per_scene=(3,))
  records["frames"] = records["frames"][:0]
  problems, _ = validate.validate_path(_small_store(tmp_path, records))
  assert problems[0].endswith("d.zarr: array 'frames' is empty")
  assert "scene 0 frame_index_interval [0, 3) is outside [0, 0]" in problems[1]


def test_agent_intervals_that_skip_rows(tmp_path):
  records = factory.scene_records(frames_per_scene=(3, 3))
  records["frames"]["agent_index_interval"][4:] += 1  # a gap after frame 3
  records["frames"]["agent_index_interval"][-1, 1] -= 1
  problem = _only_problem(_small_store(tmp_path, records))
  assert (
      "frame 4 agent_index_interval [9, 11) does not start where frame 3 "
      in (problem)
  )


def test_missing_zarray(tmp_path):
  path = _small_store(tmp_path)
  (tmp_path / "d.zarr" / "traffic_light_faces" / ".zarray").unlink()
  assert "missing array 'traffic_light_faces' (no traffic_light_faces/" in (
      _only_problem(path)
  )
  with pytest.raises(l5_zarr.L5FormatError, match="missing array"):
    l5_zarr.L5ZarrDataset(path)


def test_intact_stores_validate_ok(tmp_path):
  problems, summary = validate.validate_path(_small_store(tmp_path))
  assert problems == [] and "2 scenes, 6 frames, 12 agents" in summary
  if REAL_ZARR.is_dir():
    problems, summary = validate.validate_path(str(REAL_ZARR))
    assert problems == [] and "20802 agents" in summary


# ------------------------------------------------------------------ records


@pytest.fixture(scope="module")
def built_records(tmp_path_factory):
  """The builder dir of the test scenes' scene records (do not damage)."""
  return tfds_builders.build_scene_records(
      scene_records.ListSource(scene_records.straight_scenes()),
      scene_records.data_config(),
      str(tmp_path_factory.mktemp("records")),
  )


@pytest.fixture
def records(built_records, tmp_path):
  """(a copy of the scene records' builder dir, its record file path)."""
  folder = str(tmp_path / "scene_records" / "1.0.0")
  shutil.copytree(built_records, folder)
  (name,) = [n for n in os.listdir(folder) if ".array_record" in n]
  return folder, os.path.join(folder, name)


def test_intact_records_have_checksums_and_validate_ok(records):
  folder, record_file = records
  recorded = integrity.read_checksums(folder)
  assert list(recorded) == [os.path.basename(record_file)]
  problems, summary = validate.validate_path(os.path.dirname(folder))
  assert problems == [] and "1 record dataset(s), 3 records decoded" in summary
  assert len(tfds_builders.open_scenes(folder)) == 3


def test_truncated_record_file(records):
  folder, record_file = records
  with open(record_file, "r+b") as f:
    f.truncate(1000)
  with pytest.raises(
      integrity.ChecksumError,
      match=r"array_record-00000-of-00001: record file has 1000 bytes, "
      r"\d+ were written \(truncated or changed\); delete .*1.0.0 to rebuild",
  ):
    tfds_builders.open_scenes(folder)
  (problem,) = _problems(_run("experiments.validate_data", folder))
  assert "record file has 1000 bytes" in problem


def test_record_file_with_changed_bytes(records):
  folder, record_file = records
  with open(record_file, "r+b") as f:
    f.seek(4000)
    byte = f.read(1)
    f.seek(4000)
    f.write(bytes([byte[0] ^ 0x10]))
  with pytest.raises(
      integrity.ChecksumError,
      match=r"record file's sha256 differs from checksums.json \(changed\); "
      r"delete",
  ):
    tfds_builders.open_scenes(folder)
  assert "sha256 differs" in _only_problem(folder)


def test_missing_record_file(records):
  folder, record_file = records
  os.remove(record_file)
  with pytest.raises(integrity.ChecksumError, match="record file is missing"):
    tfds_builders.open_scenes(folder)
  assert "record file is missing; delete" in _only_problem(folder)


def test_records_built_before_checksums_get_them_on_first_open(records):
  folder, _ = records
  os.remove(os.path.join(folder, integrity.CHECKSUM_FILE))
  problems, summary = validate.validate_path(folder)
  assert problems == [] and "1 without checksums" in summary
  assert len(tfds_builders.open_scenes(folder)) == 3  # writes them, warns
  assert integrity.read_checksums(folder) is not None
