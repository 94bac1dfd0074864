"""Agent influence with hand-made policies whose sensitivity is known exactly."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.data import samples as samples_lib
from avplan_jax.evaluation import influence
from avplan_jax.testing import scene_factory
from configs import base
from tests import planner_weights

SHAPE = samples_lib.SampleShape(
    history_frames=2,
    future_frames=12,
    max_agents=6,
    max_lanes=2,
    max_crosswalks=1,
)
# What the default raster shows: x in [-28, 84) m, |y| <= 56 m (224 px of 0.5 m,
# ego at a quarter of the width).
WINDOW_X, WINDOW_Y = (-28.0, 84.0), 56.0
AGENT_XY = [(10.0, 3.5), (0.5, 3.5), (90.0, 3.5), (0.2, 3.5), (-30.0, 3.5)]
PARAMS = influence.InfluenceParams.from_config(base.get_config().eval)


def window_policy(samples):
  """Shifts the whole plan left by 0.01 * x of every agent inside the window.

  Removing agent a moves all T = 12 poses by 0.01 * x_a, so its influence is
  0.01 * |x_a| * sqrt(12); agents outside the window cannot matter.
  """
  xy = influence.agent_position(samples)
  inside = (
      samples.agent_exists
      & (xy[..., 0] >= WINDOW_X[0])
      & (xy[..., 0] < WINDOW_X[1])
      & (jnp.abs(xy[..., 1]) <= WINDOW_Y)
  )
  shift = jnp.where(inside, 0.01 * xy[..., 0], 0.0).sum(-1)
  future = samples.ego_future_yaw.shape[-1]
  y = jnp.broadcast_to(shift[..., None], shift.shape + (future,))
  return jnp.stack([jnp.zeros_like(y), y, jnp.zeros_like(y)], -1)


# One compilation per slots_per_call, shared by the tests (batch of 2 samples).
influence_of = jax.jit(
    functools.partial(influence.agent_influence, window_policy),
    static_argnames="slots_per_call",
)


def parked_samples(frames=(0, 1)):
  """Samples of a scene with a stopped ego and agents parked at AGENT_XY."""
  scene = scene_factory.straight_road_scene(num_agents=5, speed=0.0)
  agent_xy = np.array(scene.agent_xy)
  agent_xy[:, :5] = np.array(AGENT_XY, np.float32)
  scene = scene.replace(agent_xy=agent_xy)
  return samples_lib.samples_at_frames(scene, jnp.array(frames), SHAPE)


@pytest.mark.parametrize("slots_per_call", [0, 4])
def test_influence_exact_and_zero_outside_window(slots_per_call):
  samples = parked_samples()
  slots = [int(i) for i in np.asarray(samples.agent_track_id[0]) - 100]
  values = np.asarray(influence_of(samples, slots_per_call=slots_per_call))
  assert values.shape == (2, 6)
  expected = {0: 0.1, 1: 0.005, 2: 0.0, 3: 0.002, 4: 0.0}
  for slot, track in enumerate(slots):
    if track < 0:  # padding slot
      assert values[0, slot] == 0.0
      continue
    np.testing.assert_allclose(
        values[:, slot], expected[track] * math.sqrt(12), rtol=1e-5
    )
    if expected[track] == 0.0:
      # Outside the window: exactly zero, not merely small.
      assert (values[:, slot] == 0.0).all()


def test_counts_and_fractions_per_bin():
  samples = parked_samples()
  values = influence_of(samples)
  counts = jax.device_get(
      jax.jit(influence.influence_counts, static_argnames="params")(
          values, samples, params=PARAMS
      )
  )
  metrics = influence.influence_metrics(
      influence.add_counts(influence.zero_counts(PARAMS), counts), PARAMS
  )
  # Per sample: distances 10.6, 3.5, 90.1, 3.5, 30.2 m; very: the 10 m agent
  # (0.35); slightly: the one at x = 0.5 (0.017). Two identical samples.
  by_distance = metrics["by_distance"]
  assert by_distance["edges"] == [10.0 * i for i in range(11)]
  assert by_distance["agents"] == [4, 2, 0, 2, 0, 0, 0, 0, 0, 2, 0]
  assert by_distance["very"] == [0, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0]
  assert by_distance["slightly"] == [2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
  assert by_distance["very_fraction"][1] == 1.0
  assert by_distance["slightly_fraction"][0] == 0.5
  assert math.isnan(by_distance["very_fraction"][2])
  # Bearings 19.3, 81.9, 2.2, 86.7, 173.3 deg -> 30-deg bins from -180: 6, 8, 6, 8, 11.
  assert metrics["by_bearing"]["agents"] == [0] * 6 + [4, 0, 4, 0, 0, 2]
  assert metrics["by_sector"]["edges"] == ["front", "side", "back"]
  assert metrics["by_sector"]["agents"] == [4, 4, 2]
  assert metrics["by_sector"]["very"] == [2, 0, 0]
  assert metrics["by_sector"]["slightly"] == [0, 2, 0]
  assert metrics["num_agents"] == 10 and metrics["very_influential"] == 2
  np.testing.assert_allclose(
      metrics["mean_influence"],
      (0.1 + 0.005 + 0.002) * math.sqrt(12) / 5,
      rtol=1e-5,
  )


def test_evaluate_influence_accumulates_batches_without_padding():
  # The second batch's second sample is padding: 3 real samples of 5 agents.
  batches = [
      (parked_samples((0, 1)), np.array([True, True])),
      (parked_samples((1, 2)), np.array([True, False])),
  ]
  metrics, examples = influence.evaluate_influence(
      window_policy, batches, PARAMS, num_examples=2
  )
  assert metrics["num_agents"] == 15 and metrics["very_influential"] == 3
  assert metrics["by_sector"]["agents"] == [6, 6, 3]
  # All samples are alike (max influence 0.1 sqrt 12); two come back, unbatched.
  assert len(examples) == 2 and examples[0][0].agent_xy.shape == (6, 3, 2)
  np.testing.assert_allclose(
      examples[0][1].max(), 0.1 * math.sqrt(12), rtol=1e-5
  )
  with pytest.raises(ValueError, match="no batch"):
    influence.evaluate_influence(window_policy, [], PARAMS)


def test_thresholds_are_exclusive_below_inclusive_above():
  samples = parked_samples()
  values = jnp.array([[0.1, 0.01, 0.1000001, 0.0100001, 0.5, 0.0]] * 2)
  counts = jax.jit(influence.influence_counts, static_argnames="params")(
      values, samples, params=PARAMS
  )
  # The padding slot (index 5) never counts. Per sample, very: 0.1000001 and
  # 0.5; slightly: 0.1 and 0.0100001 (0.01 itself is not above the threshold).
  assert counts.sector[1].sum() == 4 and counts.sector[2].sum() == 4
  assert counts.sector[0].sum() == 10


def test_prediction_shift_is_flattened_l2():
  offset = jnp.broadcast_to(jnp.array([3.0, 4.0, 1.0]), (2, 12, 3))
  shift = jax.jit(influence.prediction_shift)(offset, jnp.zeros_like(offset))
  np.testing.assert_allclose(shift, [5 * math.sqrt(12)] * 2, rtol=1e-6)


def test_polar_and_sectors():
  samples = parked_samples()
  distance, bearing = jax.jit(influence.agent_polar)(samples)
  tracks = np.asarray(samples.agent_track_id[0])
  first = int(np.flatnonzero(tracks == 104)[0])  # the agent at (-30, 3.5)
  np.testing.assert_allclose(distance[0, first], math.hypot(30, 3.5), rtol=1e-6)
  np.testing.assert_allclose(bearing[0, first], math.atan2(3.5, -30), rtol=1e-6)
  sectors = influence.bearing_sector(
      jnp.radians(jnp.array([44.0, -46.0, 136.0, -179.0])), 45.0
  )
  np.testing.assert_array_equal(sectors, [0, 1, 2, 2])


def test_params_from_config_and_bad_values():
  config = base.get_config()
  params = influence.InfluenceParams.from_config(config.eval)
  assert params.num_distance_bins == 11 and params.num_bearing_bins == 12
  with config.unlocked():
    config.eval.influence_bearing_bin_deg = 25.0
  with pytest.raises(ValueError, match="influence_bearing_bin_deg=25.0"):
    influence.InfluenceParams.from_config(config.eval)


def test_rasterized_model_ignores_agents_outside_the_raster():
  # 32 x 32 px of 1 m, ego at a quarter: the raster shows x in [-8, 24), |y| < 16.
  from avplan_jax.evaluation import policies
  from avplan_jax.model import planner
  from avplan_jax.model import resnet
  from avplan_jax.pipeline.raster import rasterize
  # Boxes only (no map layers): agents are what the test is about, and it
  # halves the compile time.
  raster_params = rasterize.RasterParams(
      raster_size=(32, 32), pixel_size=1.0, map_layers=False
  )
  model = planner.Planner(
      backbone=resnet.backbone_from_name("resnet_tiny", 4, "float32"),
      future_frames=12,
      trajectory="positions",
  )
  variables = planner_weights.random_variables(
      model, (1, 32, 32, rasterize.num_channels(raster_params))
  )
  policy = policies.make_model_policy(model.apply, variables, raster_params)

  scene = scene_factory.straight_road_scene(num_agents=3, speed=0.0)
  agent_xy = np.array(scene.agent_xy)
  agent_xy[:, :3] = np.array(
      [(10.0, 3.5), (50.0, 3.5), (0.5, 20.0)], np.float32
  )
  samples = samples_lib.samples_at_frames(
      scene.replace(agent_xy=agent_xy), jnp.array([0]), SHAPE
  )
  values = np.asarray(
      jax.jit(functools.partial(influence.agent_influence, policy))(samples)
  )[0]
  by_track = dict(zip(np.asarray(samples.agent_track_id[0]).tolist(), values))
  assert by_track[100] > 0.0  # drawn: the plan depends on it
  assert (
      by_track[101] == 0.0 and by_track[102] == 0.0
  )  # off the raster: exactly 0
