"""Record codec: specs match the data model, records round-trip exactly."""

import jax
import numpy as np
import pytest
import tensorflow_datasets as tfds

from avplan_jax.data import record_codec
from avplan_jax.data import samples
from avplan_jax.data import structs
from avplan_jax.testing import scene_factory

SIZES = record_codec.SceneSizes(
    max_frames=48,
    max_agents=3,
    max_lanes=4,
    lane_points=16,
    max_crosswalks=2,
    crosswalk_points=8,
)
SHAPE = samples.SampleShape(
    history_frames=3,
    future_frames=12,
    max_agents=4,
    max_lanes=2,
    max_crosswalks=1,
)


def _scene():
  return scene_factory.straight_road_scene(num_frames=40, padded_frames=48)


def test_scene_spec_fits_factory_scene():
  record_codec.check_matches(_scene(), record_codec.scene_spec(SIZES), "scene")
  spec = record_codec.scene_spec(SIZES)
  assert spec.agent_xy == record_codec.LeafSpec(
      (48, 3, 2), np.dtype(np.float32)
  )
  assert spec.origin.dtype == np.float64
  assert spec.map.lane_valid == record_codec.LeafSpec((4, 16), np.dtype(bool))


def test_sample_spec_is_what_the_sample_builder_cuts():
  cut = samples.samples_at_frames(_scene(), np.array([7]), SHAPE)
  one = jax.tree.map(lambda x: np.asarray(x)[0], cut)
  record_codec.check_matches(
      one, record_codec.sample_spec(SIZES, SHAPE), "sample"
  )
  spec = record_codec.sample_spec(SIZES, SHAPE)
  # N = 4 agents over H + 1 = 4 history frames; M = 2 lanes of P = 16 points.
  assert spec.agent_xy.shape == (4, 4, 2)
  assert spec.map.lane_left.shape == (2, 16, 2)
  assert spec.map.crosswalk.shape == (1, 8, 2)


def test_check_matches_names_the_bad_field():
  scene = scene_factory.straight_road_scene(
      num_frames=40, padded_frames=48, padded_agents=5
  )
  with pytest.raises(
      ValueError,
      match=r"scene 3 of x.zarr: field agent_xy is "
      r"float32\[48, 5, 2\], records expect float32\[48, 3, 2\]",
  ):
    record_codec.check_matches(
        scene, record_codec.scene_spec(SIZES), "scene 3 of x.zarr"
    )
  wrong_dtype = _scene().replace(origin=np.zeros(2, np.float32))
  with pytest.raises(ValueError, match="field origin is float32"):
    record_codec.check_matches(wrong_dtype, record_codec.scene_spec(SIZES), "s")


def test_record_round_trip_keeps_values_and_dtypes():
  scene = _scene().replace(origin=np.array([683_412.123456789, -2_109.5]))
  record = record_codec.to_record(scene)
  assert set(record["map"]) == {
      "lane_left",
      "lane_right",
      "lane_valid",
      "lane_state",
      "crosswalk",
      "crosswalk_valid",
  }
  back = record_codec.from_record(structs.SceneLog, record)
  assert isinstance(back, structs.SceneLog)
  assert isinstance(back.map, structs.MapPolylines)
  for want, got in zip(jax.tree.leaves(scene), jax.tree.leaves(back)):
    np.testing.assert_array_equal(got, want)
    assert np.asarray(got).dtype == np.asarray(want).dtype


def test_from_record_names_missing_field():
  record = record_codec.to_record(_scene())
  del record["map"]["lane_state"]
  with pytest.raises(
      KeyError, match="rec 5: field 'lane_state' of MapPolylines"
  ):
    record_codec.from_record(structs.SceneLog, record, "rec 5")


def test_features_encode_and_decode_exactly_without_tensorflow():
  spec = record_codec.scene_spec(SIZES)
  feats = record_codec.features(spec)
  assert feats["agent_xy"].shape == (48, 3, 2)
  assert feats["map"]["lane_valid"].np_dtype == np.bool_
  scene = _scene().replace(origin=np.array([683_412.123456789, -2_109.5]))
  encoded = feats.encode_example(record_codec.to_record(scene))
  decoded = feats.decode_example_np(encoded)
  back = record_codec.from_record(structs.SceneLog, decoded)
  for want, got in zip(jax.tree.leaves(scene), jax.tree.leaves(back)):
    np.testing.assert_array_equal(got, want)
    assert got.dtype == np.asarray(want).dtype
  assert isinstance(feats["ego_yaw"], tfds.features.Tensor)


def test_stack_adds_a_leading_axis():
  a = {"x": np.array([1, 2]), "m": {"y": np.float32(3)}}
  b = {"x": np.array([4, 5]), "m": {"y": np.float32(6)}}
  out = record_codec.stack([a, b])
  np.testing.assert_array_equal(out["x"], [[1, 2], [4, 5]])
  np.testing.assert_array_equal(out["m"]["y"], [3, 6])
  assert out["m"]["y"].dtype == np.float32


def test_unstack_inverts_stack():
  a = {"x": np.array([1, 2]), "m": {"y": np.float32(3)}}
  b = {"x": np.array([4, 5]), "m": {"y": np.float32(6)}}
  first, second = record_codec.unstack(record_codec.stack([a, b]))
  np.testing.assert_array_equal(first["x"], [1, 2])
  np.testing.assert_array_equal(second["x"], [4, 5])
  assert second["m"]["y"] == 6 and second["m"]["y"].dtype == np.float32


def test_stack_of_structs_keeps_the_struct_class():
  scenes = [_scene(), _scene().replace(scene_index=np.int32(4))]
  batch = record_codec.stack(scenes)
  assert isinstance(batch, structs.SceneLog)
  assert isinstance(batch.map, structs.MapPolylines)
  np.testing.assert_array_equal(batch.scene_index, [0, 4])
  assert batch.agent_xy.shape == (2, 48, 3, 2)
