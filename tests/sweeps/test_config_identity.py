"""Which config fields make a run's identity (rows, trained models, evaluations)."""

import glob
import json
import pathlib

from avplan_jax import config_identity
from avplan_jax.sweeps import plan
from avplan_jax.sweeps import results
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


def test_default_perturb_solver_is_neutral_in_the_committed_rows():
  # The study's rows were made before `perturb.solver` existed, with the
  # solver that is its default: at that value the field is not part of a run.
  # They are first-edition rows, so they keep the hashes they were given.
  folder = pathlib.Path(__file__).parents[2] / "results" / "quality_grid"
  paths = sorted(glob.glob(str(folder / "results" / "*.json")))
  assert paths
  for path in paths:
    with open(path, encoding="utf-8") as f:
      row = json.load(f)
    assert results.row_edition(row) == results.FIRST_EDITION, path
    assert results.integrity_problems(row, pathlib.Path(path).name) == []
    assert "solver" not in row["config"]["perturb"]
    config = json.loads(json.dumps(row["config"]))
    config["perturb"]["solver"] = "lm_autodiff"
    assert config_identity.config_hash(config) == (
        config_identity.config_hash(row["config"])
    ), path
    config["perturb"]["solver"] = "lm_fast"
    assert config_identity.config_hash(config) != (
        config_identity.config_hash(row["config"])
    ), path
  fast = base.get_config()
  fast.perturb.solver = "lm_fast"
  first_edition = base.get_config()
  first_edition.perturb.solver = "lm_autodiff"
  assert config_identity.differences(first_edition, fast) == [
      ("perturb.solver", config_identity.MISSING, "lm_fast")
  ]
  assert plan.training_key(fast) != plan.training_key(base.get_config())


def test_logging_and_checkpoint_cadence_are_not_part_of_a_run():
  here, there = base.get_config(), base.get_config()
  there.train.log_every_steps = 7
  there.train.checkpoint_every_steps = 11
  there.train.keep_checkpoints = 1
  assert config_identity.differences(here, there) == []
  assert config_identity.config_hash(here) == config_identity.config_hash(there)
  assert plan.training_key(here) == plan.training_key(there)
  assert "log_every_steps" not in config_identity.as_json(there)["train"]
  # A weight-shaping field of the same section still counts.
  faster = base.get_config()
  faster.train.learning_rate = 2e-3
  assert config_identity.differences(here, faster) == [
      ("train.learning_rate", 1e-3, 2e-3)
  ]
  assert plan.training_key(here) != plan.training_key(faster)


def test_first_edition_rows_were_hashed_with_the_cadence_in_the_identity():
  # Why edition 1's recorded hashes are not today's: they were taken with the
  # bookkeeping fields in. Its rows are checked against their own hashes.
  path = sorted(
      (pathlib.Path(__file__).parents[2] / "results" / "quality_grid")
      .joinpath("results")
      .glob("*.json")
  )[0]
  row = json.loads(path.read_text(encoding="utf-8"))
  assert "log_every_steps" in row["config"]["train"]
  assert config_identity.stable_hash(row["config"]) == row["config_hash"]
  assert config_identity.config_hash(row["config"]) != row["config_hash"]


def test_shared_world_seeds_are_the_identity_of_a_config_without_them():
  # Rows made before `data.world_seeds` existed trained every seed on one
  # world: "shared" is that, and not part of a run; "per_run" is.
  folder = pathlib.Path(__file__).parents[2] / "results" / "quality_grid"
  paths = sorted(glob.glob(str(folder / "results" / "*.json")))
  assert paths
  with open(paths[0], encoding="utf-8") as f:
    config = json.load(f)["config"]
  assert "world_seeds" not in config["data"]
  before = config_identity.config_hash(config)
  config["data"]["world_seeds"] = "shared"
  assert config_identity.config_hash(config) == before
  config["data"]["world_seeds"] = "per_run"
  assert config_identity.config_hash(config) != before


def test_committed_rows_keep_their_hashes_as_rows_of_generator_version_4():
  # Rows made before `data.synthetic_generator_version` existed were made on
  # worlds of version 4 or earlier: absent, the field is its neutral 4, so
  # first-edition rows keep the hashes they were given and the second
  # edition's learning-curve rows the hash today's rules give them; a
  # version-5 config of the same fields is another run. Rows made since
  # (the quickstart's rerun) carry the field and today's hash.
  folder = pathlib.Path(__file__).parents[2] / "results"
  paths = sorted(folder.glob("**/results/*.json"))
  assert paths
  editions = set()
  carrying = []
  for path in paths:
    row = json.loads(path.read_text(encoding="utf-8"))
    editions.add(results.row_edition(row))
    assert results.integrity_problems(row, path.name) == [], path
    if "synthetic_generator_version" in row["config"]["data"]:
      carrying.append(path)
      assert results.row_edition(row) == results.EDITION, path
      assert row["config"]["data"]["synthetic_generator_version"] == 5, path
      assert config_identity.config_hash(row["config"]) == row["config_hash"]
      continue
    if results.row_edition(row) == results.EDITION:
      assert config_identity.config_hash(row["config"]) == row["config_hash"]
    before = config_identity.config_hash(row["config"])
    config = json.loads(json.dumps(row["config"]))
    config["data"]["synthetic_generator_version"] = 4
    assert config_identity.config_hash(config) == before, path
    config["data"]["synthetic_generator_version"] = 5
    assert config_identity.config_hash(config) != before, path
  # Both kinds are there: the check of the neutral 4 still runs.
  assert carrying and len(carrying) < len(paths)
  assert editions == {results.FIRST_EDITION, results.EDITION}
