"""Sensor error models against their closed forms, identity and per-track keys."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from avplan_jax.config_overrides import apply_overrides
from avplan_jax.pipeline.sensors import fleet_mix
from avplan_jax.pipeline.sensors import sensor_detection
from avplan_jax.pipeline.sensors import sensor_ghosts
from avplan_jax.pipeline.sensors import sensor_models
from avplan_jax.pipeline.sensors import sensor_noise
from avplan_jax.pipeline.sensors import sensor_timeline as timeline
from avplan_jax.pipeline.sensors import sensor_tracking
from avplan_jax.pipeline.sensors.sensor_params import SensorParams
from configs import base
from configs import sensors
from tests import random_samples

NUM_TRACKS = 4000  # sampling error of a std ~ 1 / sqrt(2 x 4000) ~ 1.1 %


def _ring(distance, num_tracks=NUM_TRACKS, columns=1, history=None):
  """Tracks at `distance` from the ego (origin, heading 0) on random bearings,
  static over `columns` columns (scene frames 100..), ids 1..num_tracks."""
  rng = np.random.default_rng(0)
  bearing = rng.uniform(-np.pi, np.pi, num_tracks).astype(np.float32)
  xy = np.stack([np.cos(bearing), np.sin(bearing)], -1) * np.float32(distance)
  xy = np.repeat(xy[:, None], columns, 1)
  tracks = timeline.Tracks(
      xy=jnp.asarray(xy),
      yaw=jnp.zeros((num_tracks, columns)),
      valid=jnp.ones((num_tracks, columns), bool),
      extent=jnp.tile(jnp.float32([4.0, 2.0]), (num_tracks, 1)),
      velocity=jnp.zeros((num_tracks, 2)),
      label=jnp.zeros(num_tracks, jnp.int32),
      track_id=jnp.arange(1, num_tracks + 1, dtype=jnp.int32),
  )
  history = np.ones(columns, bool) if history is None else history
  view = timeline.SensorView(
      ego_xy=jnp.zeros((columns, 2)),
      ego_yaw=jnp.zeros(columns),
      ego_valid=jnp.ones(columns, bool),
      frame=jnp.arange(100, 100 + columns, dtype=jnp.int32),
      history=jnp.asarray(history),
  )
  return tracks, view, bearing


def _radial_tangential(before, after, bearing):
  """(radial, tangential) components (num_tracks, K) of the position change."""
  delta = np.asarray(after.xy - before.xy)
  along = np.stack([np.cos(bearing), np.sin(bearing)], -1)[:, None]
  across = np.stack([-np.sin(bearing), np.cos(bearing)], -1)[:, None]
  return (delta * along).sum(-1), (delta * across).sum(-1)


def _assert_std(values, expected, tolerance=0.05):
  assert abs(np.std(values) / expected - 1.0) < tolerance, (
      np.std(values),
      expected,
  )


def _equal_trees(a, b):
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("distance", [10.0, 40.0])
def test_monocular_depth_error_grows_with_distance_squared(distance):
  params = SensorParams(range_std_per_m2=0.002)
  tracks, view, bearing = _ring(distance)
  out = sensor_noise.position_error(tracks, view, 0, 3, params)
  radial, tangential = _radial_tangential(tracks, out, bearing)
  _assert_std(radial, 0.002 * distance**2)
  assert np.abs(np.mean(radial)) < 4 * 0.002 * distance**2 / math.sqrt(
      NUM_TRACKS
  )
  np.testing.assert_allclose(tangential, 0.0, atol=1e-4 * distance)


def test_radar_like_error_good_range_poor_angle():
  params = SensorParams(range_std_m=0.3, bearing_std_rad=math.radians(1.0))
  tracks, view, bearing = _ring(50.0)
  radial, tangential = _radial_tangential(
      tracks, sensor_noise.position_error(tracks, view, 0, 3, params), bearing
  )
  _assert_std(radial, 0.3)
  _assert_std(tangential, 50.0 * math.radians(1.0))


def test_stereo_profile_has_the_disparity_depth_error():
  profile = base.sensor_profile()
  profile.stereo_baseline_m, profile.stereo_focal_px = 0.5, 800.0
  profile.stereo_disparity_std_px = 0.4
  params = SensorParams.from_config(profile)
  assert params.range_std_per_m2 == pytest.approx(0.4 / (0.5 * 800.0))
  tracks, view, bearing = _ring(30.0)
  radial, _ = _radial_tangential(
      tracks, sensor_noise.position_error(tracks, view, 0, 3, params), bearing
  )
  _assert_std(radial, 30.0**2 * 0.4 / 400.0)


def test_error_correlation_is_the_per_track_share_of_variance():
  params = SensorParams(range_std_m=1.0, error_correlation=0.7)
  tracks, view, bearing = _ring(20.0, columns=2)
  radial, _ = _radial_tangential(
      tracks, sensor_noise.position_error(tracks, view, 0, 3, params), bearing
  )
  _assert_std(radial[:, 0], 1.0)
  correlation = np.corrcoef(radial[:, 0], radial[:, 1])[0, 1]
  assert abs(correlation - 0.7) < 4 * (1 - 0.7**2) / math.sqrt(NUM_TRACKS)


def test_heading_and_size_errors():
  params = SensorParams(
      heading_std_rad=0.05, heading_std_rad_per_m=0.001, size_std_fraction=0.1
  )
  tracks, view, _ = _ring(50.0)
  turned = sensor_noise.heading_error(tracks, view, 0, 3, params)
  _assert_std(turned.yaw, 0.05 + 0.001 * 50.0)
  sized = sensor_noise.size_error(tracks, 0, 3, params)
  _assert_std(sized.extent[:, 0] / 4.0 - 1.0, 0.1)
  _assert_std(sized.extent[:, 1] / 2.0 - 1.0, 0.1)


@pytest.mark.parametrize("distance", [20.0, 50.0, 80.0])
def test_detection_fraction_follows_the_probability_curve(distance):
  params = SensorParams(
      detect_half_range_m=50.0, detect_softness_m=10.0, detect_max_prob=0.9
  )
  tracks, view, _ = _ring(distance)
  missed = np.asarray(sensor_detection.missed(tracks, view, 0, 3, params))
  p = 0.9 / (1.0 + math.exp(-(50.0 - distance) / 10.0))
  assert float(sensor_detection.detection_probability(distance, params)) == (
      pytest.approx(p, rel=1e-6)
  )
  sampling = 4.0 * math.sqrt(p * (1 - p) / NUM_TRACKS)
  assert abs((1.0 - missed.mean()) - p) < sampling


def test_field_of_view_and_range_are_hard_cuts():
  params = SensorParams(fov_deg=90.0, max_range_m=30.0)
  tracks, view, bearing = _ring(20.0)
  missed = np.asarray(sensor_detection.missed(tracks, view, 0, 3, params))[:, 0]
  np.testing.assert_array_equal(missed, np.abs(bearing) > np.pi / 4)
  far, view, _ = _ring(30.5, num_tracks=10)
  assert np.asarray(sensor_detection.missed(far, view, 0, 3, params)).all()


def test_latency_shifts_by_exactly_n_frames():
  sample = random_samples.random_sample(1, num_agents=6, history=4, future=5)
  tracks, _ = timeline.to_tracks(sample)
  out = sensor_tracking.lag(tracks, SensorParams(latency_frames=3.0))
  np.testing.assert_array_equal(out.xy[:, 3:], tracks.xy[:, :-3])
  np.testing.assert_array_equal(out.yaw[:, 3:], tracks.yaw[:, :-3])
  np.testing.assert_array_equal(out.valid[:, 3:], tracks.valid[:, :-3])
  assert not np.asarray(out.valid[:, :3]).any()
  np.testing.assert_array_equal(out.xy[:, :3], 0.0)


def test_id_switches_every_fragment_frames_at_a_per_track_phase():
  period = 20
  params = SensorParams(fragment_frames=float(period))
  tracks, view, _ = _ring(10.0, num_tracks=200, columns=60)
  epoch = np.asarray(sensor_tracking.epochs(tracks, view, 0, 3, params))
  switches = np.diff(epoch, axis=1)
  assert set(np.unique(switches)) <= {0, 1}
  # 59 frame steps: each track switches floor or ceil of 59 / period times,
  # exactly period frames apart.
  counts = switches.sum(1)
  assert set(np.unique(counts)) <= {2, 3}
  for row in switches[:20]:
    gaps = np.diff(np.flatnonzero(row))
    np.testing.assert_array_equal(gaps, period)
  # The phase is uniform: switch frames spread over every residue.
  first = np.argmax(switches, axis=1)
  assert len(np.unique(first % period)) == period


def test_fragmentation_splits_a_slot_at_the_switch():
  # 3 history columns + 2 future; a period of 3 frames splits each track once
  # in the history; 4 slots, 2 real tracks, 2 free.
  tracks, view, _ = _ring(
      10.0, num_tracks=4, columns=5, history=np.array([1, 1, 1, 0, 0], bool)
  )
  tracks = tracks.replace(
      valid=tracks.valid.at[2:].set(False),
      track_id=jnp.int32([5, 6, -1, -1]),
      xy=tracks.xy.at[2:].set(0.0),
      extent=tracks.extent.at[2:].set(0.0),
  )
  params = SensorParams(fragment_frames=3.0)
  epoch = np.asarray(sensor_tracking.epochs(tracks, view, 0, 3, params))
  out = sensor_tracking.fragment(tracks, view, 0, 3, params)
  for slot in range(2):
    current = epoch[slot, 2]
    older = epoch[slot, :3] < current
    assert int(out.track_id[slot]) == int(
        sensor_tracking.fragment_id(tracks.track_id[slot], current)
    )
    np.testing.assert_array_equal(out.valid[slot, :3], ~older)
    np.testing.assert_array_equal(
        out.valid[slot, 3:], epoch[slot, 3:] == current
    )
  moved = [int(t) for t in out.track_id[2:] if t != -1]
  expected = [
      int(sensor_tracking.fragment_id(tracks.track_id[s], epoch[s, 2] - 1))
      for s in range(2)
      if (epoch[s, :3] < epoch[s, 2]).any()
  ]
  assert moved == expected


def test_false_positives_follow_rate_times_lifetime():
  params = SensorParams(
      false_positives_per_frame=0.5,
      false_positive_lifetime_frames=4.0,
      false_positive_range_m=40.0,
      fov_deg=120.0,
  )
  _, view, _ = _ring(10.0, num_tracks=1, columns=1)
  ghosts = jax.jit(
      jax.vmap(lambda scene: sensor_ghosts.ghost_tracks(view, 0, scene, params))
  )(jnp.arange(400))
  valid = np.asarray(ghosts.valid[..., 0])  # (scenes, G)
  present = valid.sum(-1)
  xy = np.asarray(ghosts.xy[..., 0, :])[valid]
  assert (np.linalg.norm(xy, axis=-1) <= 40.0 + 1e-4).all()
  assert (
      np.abs(np.arctan2(xy[:, 1], xy[:, 0])) <= math.radians(60) + 1e-5
  ).all()
  # Binomial(G', 0.25) per frame with 0.5 x 4 = 2 expected ghosts present.
  assert abs(np.mean(present) - 2.0) < 4 * math.sqrt(2.0 * 0.75 / 400)


def test_same_track_same_draws_in_any_slot_and_sample():
  params = SensorParams(range_std_m=1.0, heading_std_rad=0.1)
  tracks, view, _ = _ring(10.0, num_tracks=4, columns=3)
  swapped = jax.tree.map(lambda x: x[::-1], tracks)
  a = sensor_noise.position_error(tracks, view, 0, 3, params)
  b = sensor_noise.position_error(swapped, view, 0, 3, params)
  np.testing.assert_allclose(
      np.asarray(a.xy - tracks.xy),
      np.asarray(b.xy - swapped.xy)[::-1],
      atol=1e-6,
  )
  # Shifting the window by one frame: the shared frames keep their errors.
  later = view.replace(frame=view.frame + 1)
  c = sensor_noise.position_error(tracks, later, 0, 3, params)
  np.testing.assert_allclose(
      np.asarray(a.xy)[:, 1:], np.asarray(c.xy)[:, :-1], atol=1e-6
  )


def test_identity_profile_is_bitwise_identity_batched_and_jitted():
  sample = random_samples.random_sample(
      2, batch_shape=(2, 3), num_agents=6, history=3, future=4
  )
  _equal_trees(sensor_models.sense_sample(sample, SensorParams(), 7), sample)
  # AV-grade in a mixed fleet, with traced (P,) params: still the identity for
  # the scenes it records.
  config = apply_overrides(
      base.get_config(), sensors.mix_overrides({"av_lidar_suite": 1.0})
  )
  fleet = fleet_mix.Fleet.from_config(config.degrade.fleet)
  flat = jax.tree.map(lambda x: x.reshape((6,) + x.shape[2:]), sample)
  _equal_trees(
      fleet_mix.sense_batch(flat, fleet.params, fleet.proportions, 7), flat
  )


def test_every_named_profile_loads_and_changes_a_sample():
  sample = random_samples.random_sample(
      3, batch_shape=(4,), num_agents=6, history=3, future=4
  )
  for name in sensors.NAMES:
    config = apply_overrides(
        base.get_config(), sensors.mix_overrides({name: 1.0})
    )
    fleet = fleet_mix.Fleet.from_config(config.degrade.fleet)
    assert fleet.names == (name,)
    params = SensorParams(*(float(v[0]) for v in fleet.params))
    assert params.is_identity == (name == "av_lidar_suite")
    assert set(sensors.cost(name)) == {
        "sensor_usd_per_vehicle",
        "driving_usd_per_hour",
    }
    out = fleet_mix.sense_batch(sample, fleet.params, fleet.proportions, 0)
    changed = not np.array_equal(
        np.asarray(out.agent_xy), np.asarray(sample.agent_xy)
    )
    assert changed == (name != "av_lidar_suite"), name
    # The padding contract: invalid entries are zero, padding slots are -1.
    valid = np.asarray(out.agent_valid)
    assert (np.asarray(out.agent_xy)[~valid] == 0).all()
    seen = valid.any(-1)
    assert ((np.asarray(out.agent_track_id) == -1) == ~seen).all()


def test_bad_profile_fields_are_named():
  profile = base.sensor_profile()
  profile.latency_frames = 11
  with pytest.raises(ValueError, match="latency_frames"):
    SensorParams.from_config(profile, "p")
  config = base.get_config()
  with pytest.raises(ValueError, match="proportions"):
    fleet_mix.Fleet.from_config(
        apply_overrides(
            config,
            {
                "degrade.fleet.names": ("a", "b"),
                "degrade.fleet.proportions": (0.5, 0.6),
            },
        ).degrade.fleet
    )
  assert fleet_mix.Fleet.from_config(config.degrade.fleet) is None
