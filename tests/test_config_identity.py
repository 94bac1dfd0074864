"""Which config fields make a run's identity (rows, trained models, evaluations)."""

import glob
import json
import pathlib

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


def test_evaluation_pictures_are_not_part_of_a_run():
  here, there = base.get_config(), base.get_config()
  there.eval.pictures = False
  assert config_identity.differences(here, there) == []
  assert config_identity.config_hash(here) == config_identity.config_hash(there)
  old = json.loads(here.to_json_best_effort())
  del old["eval"]["pictures"]  # a row made before the field
  assert config_identity.config_hash(old) == config_identity.config_hash(here)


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


def test_default_perturb_solver_keeps_the_committed_rows_hashes():
  # The study's rows were made before `perturb.solver` existed, with the
  # solver that is its default: at that value the field is not part of a run.
  folder = pathlib.Path(__file__).parent.parent / "results" / "quality_grid"
  paths = sorted(glob.glob(str(folder / "results" / "*.json")))
  assert paths
  for path in paths:
    with open(path, encoding="utf-8") as f:
      row = json.load(f)
    assert "solver" not in row["config"]["perturb"]
    config = json.loads(json.dumps(row["config"]))
    config["perturb"]["solver"] = "lm_autodiff"
    assert config_identity.config_hash(config) == row["config_hash"], path
    config["perturb"]["solver"] = "lm_fast"
    assert config_identity.config_hash(config) != row["config_hash"], path
  fast = base.get_config()
  fast.perturb.solver = "lm_fast"
  first_edition = base.get_config()
  first_edition.perturb.solver = "lm_autodiff"
  assert config_identity.differences(first_edition, fast) == [
      ("perturb.solver", config_identity.MISSING, "lm_fast")
  ]
  assert plan.training_key(fast) != plan.training_key(base.get_config())
