"""The synthetic generator's version is part of a run: rows and run folders
made on older worlds are told apart from today's, L5 runs are untouched."""

import json

import pytest

from avplan_jax import config_identity
from avplan_jax.config_overrides import apply_overrides
from avplan_jax.sweeps import plan
from avplan_jax.sweeps import results
from avplan_jax.synthetic.dataset import generate
from avplan_jax.train import run_config
from avplan_jax.workflows import provision
from avplan_jax.workflows import rerun_row
from avplan_jax.workflows import sweep_runner as runner
from configs import base
from tests import training_fixtures
from tests.tiny_sweep import tiny_sweep

FIELD = config_identity.GENERATOR_FIELD


def _older(config, version=4):
  return apply_overrides(config, {FIELD: version}, "older world")


def _row(config) -> dict:
  """A row of `config` as `sweep_runner.execute` writes its identity."""
  return {"edition": results.EDITION, "config": config_identity.as_json(config)}


def test_the_config_asks_for_the_worlds_this_code_makes():
  assert base.get_config().data.synthetic_generator_version == int(
      generate.GENERATOR_VERSION
  )
  assert provision.code_generator_version() == 5


def test_rows_of_version_4_and_5_are_told_apart_and_record_it():
  now = base.get_config()
  then = _older(now)
  # A version-4 row made before the field: the field is absent from it.
  assert "synthetic_generator_version" not in _row(then)["config"]["data"]
  assert _row(now)["config"]["data"]["synthetic_generator_version"] == 5
  assert config_identity.config_hash(then) != config_identity.config_hash(now)
  assert plan.training_key(then) != plan.training_key(now)
  assert config_identity.differences(then, now) == [
      (FIELD, config_identity.MISSING, 5)
  ]


def test_a_row_on_older_worlds_is_set_aside_by_a_sweep(tmp_path):
  run = plan.expand(tiny_sweep(tmp_path / "data"))[0]
  workdir = str(tmp_path / "sweep")
  path = results.result_path(workdir, run.name)
  (tmp_path / "sweep" / "results").mkdir(parents=True)
  with open(path, "w") as f:
    json.dump(_row(_older(run.config)), f)
  assert runner.finished_row(workdir, run) is None
  line = runner.set_aside_stale_row(workdir, run)
  assert f"{FIELD}: row <absent: 4>, now 5" in line and "\n" not in line
  assert not (tmp_path / "sweep" / "results" / f"{run.name}.json").exists()
  # A row of today's worlds is the run's.
  with open(path, "w") as f:
    json.dump(_row(run.config), f)
  assert runner.finished_row(workdir, run) is not None


def test_a_resume_on_older_worlds_is_refused_in_one_line(tmp_path):
  config = training_fixtures.tiny_config()
  run_config.save_config(config, str(tmp_path))
  run_config.check_workdir(config, str(tmp_path))  # the same worlds resume
  # A run folder saved before the field existed trained on version 4.
  training_fixtures.drop_saved_field(
      tmp_path, "data", "synthetic_generator_version"
  )
  with pytest.raises(run_config.WorkdirConfigError) as caught:
    run_config.check_workdir(config, str(tmp_path))
  message = str(caught.value)
  assert "\n" not in message and FIELD in message
  assert "generator version 4" in message and "version 5" in message
  run_config.check_workdir(_older(config), str(tmp_path))


def test_runs_on_l5_scenes_ignore_the_field(tmp_path):
  l5 = base.get_config()
  l5.data.source = "l5"
  older = _older(l5)
  assert config_identity.config_hash(older) == config_identity.config_hash(l5)
  assert config_identity.differences(older, l5) == []
  assert (
      "synthetic_generator_version" not in config_identity.as_json(l5)["data"]
  )
  provision.check_generator_version(older)  # no generator, nothing to refuse
  run_config.save_config(older, str(tmp_path))
  run_config.check_workdir(l5, str(tmp_path))


def test_worlds_of_another_version_are_not_made():
  with pytest.raises(ValueError) as caught:
    provision.dataset_path(_older(base.get_config()), "train")
  message = str(caught.value)
  assert "\n" not in message
  assert "synthetic_generator_version=4" in message and "version 5" in message


def test_a_rerun_of_an_older_row_runs_on_todays_worlds_and_says_so():
  row_config = _older(training_fixtures.tiny_config())
  config, note = rerun_row.on_todays_generator(row_config)
  assert config.data.synthetic_generator_version == 5
  assert "generator version 4" in note and "expected to differ" in note
  same, none = rerun_row.on_todays_generator(config)
  assert none is None and same.data.synthetic_generator_version == 5
