"""Mixed fleets: the scene -> profile assignment and its proportions."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax import config_identity
from avplan_jax.config_overrides import apply_overrides
from avplan_jax.pipeline.sensors import fleet_mix
from avplan_jax.sweeps import plan
from configs import base
from configs import sensor_fleet
from configs import sensors
from configs.sweeps import sensor_mix


@pytest.mark.parametrize("proportions", [(0.1, 0.9), (0.2, 0.5, 0.3), (1.0,)])
@pytest.mark.parametrize("num_scenes", [100, 1000])
def test_proportions_hold_within_a_few_scenes(proportions, num_scenes):
  index = np.asarray(
      fleet_mix.assign_profile(jnp.arange(num_scenes), 3, proportions)
  )
  counts = np.bincount(index, minlength=len(proportions))
  # A Weyl sequence's discrepancy is O(log S / S): within 3 scenes here
  # (independent draws would be off by ~sqrt(S w (1 - w)), 9 at S = 1000).
  np.testing.assert_allclose(
      counts, np.asarray(proportions) * num_scenes, atol=3
  )


def test_assignment_is_a_pure_function_of_scene_and_seed():
  scenes = jnp.arange(500)
  a = fleet_mix.assign_profile(scenes, 0, (0.3, 0.7))
  jitted = jax.jit(fleet_mix.assign_profile)(scenes[::-1], 0, (0.3, 0.7))
  np.testing.assert_array_equal(a, jitted[::-1])  # order and jit do not matter
  np.testing.assert_array_equal(
      fleet_mix.assign_profile(scenes.reshape(5, 100), 0, (0.3, 0.7)),
      a.reshape(5, 100),
  )
  other = fleet_mix.assign_profile(scenes, 1, (0.3, 0.7))
  assert (np.asarray(a) != np.asarray(other)).mean() > 0.2  # seeds differ


def test_uniform_is_in_unit_interval():
  u = np.asarray(fleet_mix.scene_uniform(jnp.arange(100000), 5))
  assert (u >= 0).all() and (u < 1).all()


def test_sweep_cells_name_their_mix_and_hours():
  config = sensor_mix.get_config("cpu")
  names = [c["name"] for c in config.sweep.cells]
  assert "av_lidar_suite_10__dashcam_90" in names
  assert "dashcam_100__4x" in names
  cell = dict(zip(names, config.sweep.cells))["av_lidar_suite_10__dashcam_90"]
  assert cell["overrides"]["degrade.fleet.proportions"] == (0.1, 0.9)
  assert cell["overrides"]["degrade.fleet.profile_1.fov_deg"] == 130.0


def test_default_fleet_leaves_config_identity_as_before_it_existed():
  config = base.get_config()
  tree = config.to_dict()
  del tree["degrade"]["fleet"]  # a row written before the fleet existed
  old = config_identity.config_hash(json.loads(json.dumps(tree)))
  assert config_identity.config_hash(config) == old
  assert not config_identity.differences(tree, config)
  # A fleet enters the identity, with its used profile slots only.
  mixed = apply_overrides(config, sensors.mix_overrides({"dashcam": 1.0}))
  assert plan.training_key(mixed) != plan.training_key(config)
  fleet = config_identity.as_json(mixed)["degrade"]["fleet"]
  assert sorted(k for k in fleet if k.startswith("profile_")) == ["profile_0"]
  edited = apply_overrides(mixed, {"degrade.fleet.profile_2.fov_deg": 10.0})
  assert plan.training_key(edited) == plan.training_key(mixed)


def test_sensor_fleet_config_parses_its_shares():
  config = sensor_fleet.get_config("av_lidar_suite=0.1,dashcam=0.9")
  assert config.degrade.fleet.names == ("av_lidar_suite", "dashcam")
  assert config.degrade.fleet.proportions == (0.1, 0.9)
  assert config.degrade.fleet.profile_1.latency_frames == 2
  fleet = fleet_mix.Fleet.from_config(config.degrade.fleet)
  assert fleet.names == ("av_lidar_suite", "dashcam")
  assert sensor_fleet.get_config("").to_dict() == base.get_config().to_dict()
  with pytest.raises(ValueError, match="NAME=SHARE"):
    sensor_fleet.get_config("dashcam")
  with pytest.raises(KeyError, match="nope"):
    sensor_fleet.get_config("nope=1")
