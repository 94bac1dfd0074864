"""Track-id churn of the synthetic tracker, against the real L5 scene's.

Geometric sensor noise is drawn per track id, so how long an id lives sets how
long each noise draw lasts: the synthetic world's ids are meant to live about
as long as the real scene's (`perception.IdChurn`).
"""

import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.data import datasets
from avplan_jax.data import describe
from avplan_jax.data import l5_zarr
from avplan_jax.data import samples
from avplan_jax.pipeline.sensors import degrade
from avplan_jax.synthetic.dataset import generate
from avplan_jax.synthetic.perception import perception
from configs import base
from tests import shared_data

# Kept frames per track id of the real L5 scene (p10 / p50 / p90), as
# `describe_data SYNTH --compare REAL.zarr` prints them (kept_tracks.*).
REAL_LIFETIME_FRAMES = {
    "p10_frames": 3.0,
    "p50_frames": 6.0,
    "p90_frames": 40.0,
}
# The synthetic world's median and p90 are held within +-50 % of the real ones.
BAND = 0.5
_FIXED_LIFE_4 = perception.IdChurn(median_frames=4.0, log_sd=0.0, min_frames=1)


def _kept_track_lengths(path) -> dict:
  config = base.get_config()
  source = datasets.open_scene_source(str(path), config)
  summary = describe.describe_source(
      source, l5_zarr.SceneReadOptions.from_config(config.data), progress=False
  )
  return summary["kept_tracks"]


def _one_object(frames_reported, num_frames=20):
  """(F, 1, 1) reported mask of one object reported at `frames_reported`."""
  reported = np.zeros((num_frames, 1, 1), bool)
  reported[list(frames_reported), 0, 0] = True
  return reported


def test_ids_switch_after_each_lifetime_and_after_a_gap():
  reported = _one_object([*range(10), *range(12, 20)])
  keys = np.array([5]), np.array([[9]])
  fragment = perception.id_fragments(reported, *keys, _FIXED_LIFE_4)[:, 0, 0]
  expected = [0] * 4 + [1] * 4 + [2] * 4 + [3] * 4 + [4] * 4
  np.testing.assert_array_equal(fragment, expected)
  # Without the gap rule the lifetime runs on over the gap (reported frames).
  across = perception.IdChurn(
      new_id_after_gap=False, median_frames=4.0, log_sd=0.0, min_frames=1
  )
  fragment = perception.id_fragments(reported, *keys, across)[:, 0, 0]
  expected = [0] * 4 + [1] * 4 + [2] * 6 + [3] * 4 + [4] * 2
  np.testing.assert_array_equal(fragment, expected)
  # No churn: one fragment from the first report on.
  late = _one_object(range(3, 20))
  fragment = perception.id_fragments(late, *keys, perception.NO_CHURN)
  np.testing.assert_array_equal(fragment[:, 0, 0], [-1] * 3 + [0] * 17)


def test_lifetimes_are_drawn_per_scene_and_object_whatever_the_batch():
  rng = np.random.default_rng(0)
  reported = rng.random((60, 2, 3)) < 0.9
  scene_keys = np.array([11, 12])
  object_keys = np.array([[1, 2, 3], [1, 2, 3]])
  churn = perception.IdChurn()
  both = perception.id_fragments(reported, scene_keys, object_keys, churn)
  alone = perception.id_fragments(
      reported[:, 1:, 1:], scene_keys[1:], object_keys[1:, 1:], churn
  )
  np.testing.assert_array_equal(both[:, 1:, 1:], alone)
  # Other scene keys, other lifetimes (same reports).
  other = perception.id_fragments(
      reported, scene_keys + 100, object_keys, churn
  )
  assert (other != both).any()


def test_track_ids_count_from_one_per_scene_by_first_appearance():
  # Rows in L5 order (scene, frame): object 4 seen first, then object 1, then
  # object 4's second fragment; scene 1 starts again from 1.
  scene = np.array([0, 0, 0, 0, 0, 1, 1])
  obj = np.array([4, 4, 1, 4, 1, 2, 2])
  fragment = np.array([0, 0, 0, 1, 0, 0, 1])
  ids = perception.track_ids(scene, obj, fragment)
  np.testing.assert_array_equal(ids, [1, 1, 2, 3, 2, 1, 2])
  assert ids.dtype == np.uint64


@shared_data.needs_l5_sample
def test_the_real_scene_lifetimes_are_the_recorded_ones():
  found = _kept_track_lengths(shared_data.L5_SAMPLE_ZARR)
  for key, value in REAL_LIFETIME_FRAMES.items():
    assert found[key] == value, key


@pytest.fixture(scope="module")
def small_world(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("churn") / "world")
  return generate.generate_dataset(
      out, 4 / generate.SCENES_PER_HOUR, seed=1, progress=False, workers=1
  )


def test_a_generated_world_churns_ids_like_the_real_scene(small_world):
  found = _kept_track_lengths(small_world)
  for key in ("p50_frames", "p90_frames"):
    real = REAL_LIFETIME_FRAMES[key]
    assert (1 - BAND) * real <= found[key] <= (1 + BAND) * real, (key, found)


def test_geometric_noise_is_drawn_per_churned_id(small_world):
  # Through the reader and the sampler, each track id of a generated scene
  # keeps one rotation offset in every sample it is in, and a new id (the same
  # object after a switch, or another object) draws its own.
  config = base.get_config()
  scene = datasets.open_scene_source(small_world, config).read_scene(0)
  shape = samples.SampleShape(
      history_frames=2,
      future_frames=1,
      max_agents=32,
      max_lanes=1,
      max_crosswalks=1,
  )
  batch = samples.samples_at_frames(scene, jnp.arange(3, 240, 3), shape)
  params = degrade.DegradeParams(rotation_noise_rad=0.2)
  out = degrade.degrade_sample(batch, params, 7)
  turn = np.angle(np.exp(1j * (np.asarray(out.agent_yaw) - batch.agent_yaw)))
  ids = np.asarray(batch.agent_track_id)
  offset_of = {}
  for k, n in zip(*np.nonzero(ids >= 0)):
    valid = np.asarray(batch.agent_valid[k, n])
    if not valid.any():
      continue
    offset = turn[k, n][valid]
    np.testing.assert_allclose(offset, offset[0], atol=1e-5)
    offset_of.setdefault(int(ids[k, n]), []).append(float(offset[0]))
  spread = {i: max(o) - min(o) for i, o in offset_of.items()}
  assert max(spread.values()) < 1e-4, spread  # one offset per id...
  assert len(offset_of) > 100  # ...of many short-lived ids in one scene
  # The draw follows the id, not the object or slot: renumbered ids (id + 1)
  # take the offsets the next id had.
  renumbered = batch.replace(
      agent_track_id=jnp.where(ids >= 0, ids + 1, -1).astype(jnp.int32)
  )
  out = degrade.degrade_sample(renumbered, params, 7)
  turn = np.angle(np.exp(1j * (np.asarray(out.agent_yaw) - batch.agent_yaw)))
  checked = 0
  for k, n in zip(*np.nonzero(ids >= 0)):
    valid = np.asarray(batch.agent_valid[k, n])
    if valid.any() and int(ids[k, n]) + 1 in offset_of:
      expected = offset_of[int(ids[k, n]) + 1][0]
      assert turn[k, n][valid][0] == pytest.approx(expected, abs=1e-4)
      checked += 1
  assert checked > 1000
  first = np.array([o[0] for o in offset_of.values()])
  assert np.std(first) == pytest.approx(0.2, rel=0.2)  # 0.2 * N(0, 1) each
