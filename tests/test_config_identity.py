"""Which config fields make a run's identity (rows, trained models, evaluations)."""

import json

from avplan_jax import config_identity
from avplan_jax.sweeps import plan
from configs import base


def test_the_data_cache_folder_is_not_part_of_a_run():
  here, there = base.get_config(), base.get_config()
  there.data.root = "/somewhere/else"
  assert config_identity.differences(here, there) == []
  assert config_identity.config_hash(here) == config_identity.config_hash(there)
  assert plan.training_key(here) == plan.training_key(there)
  assert "root" not in config_identity.as_json(there)["data"]


def test_open_loop_stride_is_neutral_at_one_and_counts_otherwise():
  config = base.get_config()
  old = json.loads(config.to_json_best_effort())
  del old["eval"]["open_loop_frame_stride"]  # a row made before the field
  assert config_identity.differences(old, config) == []
  strided = base.get_config()
  strided.eval.open_loop_frame_stride = 3
  assert config_identity.differences(old, strided) == [
      ("eval.open_loop_frame_stride", config_identity.MISSING, 3)
  ]
  # An evaluation setting: the trained model is the same.
  assert plan.training_key(strided) == plan.training_key(config)


def test_flatten_keeps_sequences_as_values_unless_asked():
  tree = {"degrade": {"fleet": {"names": ("a", "b")}, "range_m": 20.0}}
  assert config_identity.flatten(tree) == {
      "degrade.fleet.names": ("a", "b"),
      "degrade.range_m": 20.0,
  }
  assert config_identity.flatten(tree, "x.", sequences=True) == {
      "x.degrade.fleet.names.0": "a",
      "x.degrade.fleet.names.1": "b",
      "x.degrade.range_m": 20.0,
  }
