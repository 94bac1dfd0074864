"""Local geodetic frame -> ECEF -> world, against textbook WGS84 values."""

import json

import numpy as np
import pytest

from avplan_jax.data import geodetic

WGS84_A = 6378137.0
WGS84_B = 6356752.314245  # a * (1 - 1 / 298.257223563)


def test_geodetic_to_ecef_known_points():
  points = geodetic.geodetic_to_ecef(
      [0.0, 0.0, 90.0, 0.0], [0.0, 90.0, 0.0, 180.0], [0.0, 0.0, 0.0, 10.0]
  )
  np.testing.assert_allclose(
      points,
      [
          [WGS84_A, 0, 0],
          [0, WGS84_A, 0],
          [0, 0, WGS84_B],
          [-WGS84_A - 10.0, 0, 0],
      ],
      atol=1e-6,
  )


def test_geodetic_to_ecef_keeps_batch_shape():
  assert geodetic.geodetic_to_ecef(
      np.zeros((2, 3)), np.zeros((2, 3)), 0.0
  ).shape == (2, 3, 3)


def test_axes_at_equator_and_prime_meridian():
  # ENU at (0, 0): east = +y, north = +z, up = +x of ECEF.
  axes = geodetic.local_frame_axes(0.0, 0.0, 0.0)
  np.testing.assert_allclose(
      axes, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-15
  )


def test_bearing_turns_the_y_axis_clockwise_from_north():
  # Bearing 90 deg: y points East (ECEF +y at (0, 0)); x = -north (ECEF -z).
  axes = geodetic.local_frame_axes(0.0, 0.0, 90.0)
  np.testing.assert_allclose(axes[:, 1], [0, 1, 0], atol=1e-15)
  np.testing.assert_allclose(axes[:, 0], [0, 0, -1], atol=1e-15)
  np.testing.assert_allclose(axes[:, 2], [1, 0, 0], atol=1e-15)


def test_axes_are_rotations_for_any_batch():
  rng = np.random.default_rng(0)
  lat, lng, bearing = (
      rng.uniform(-80, 80, (4, 2)),
      rng.uniform(-180, 180, (4, 2)),
      rng.uniform(0, 360, (4, 2)),
  )
  axes = geodetic.local_frame_axes(lat, lng, bearing)
  assert axes.shape == (4, 2, 3, 3)
  np.testing.assert_allclose(
      axes @ np.swapaxes(axes, -1, -2),
      np.broadcast_to(np.eye(3), axes.shape),
      atol=1e-12,
  )
  np.testing.assert_allclose(np.linalg.det(axes), 1.0, atol=1e-12)


def test_local_to_world_inverts_world_to_ecef():
  # A world frame that is ENU at (0, 0) shifted by 5 m along ECEF x: a local
  # point at the same frame comes back as itself minus that shift along up.
  axes = geodetic.local_frame_axes(0.0, 0.0, 0.0)
  world_to_ecef = np.eye(4)
  world_to_ecef[:3, :3] = axes
  world_to_ecef[:3, 3] = [WGS84_A + 5.0, 0.0, 0.0]
  origin = geodetic.geodetic_to_ecef(0.0, 0.0, 0.0)
  points = np.array([[[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]])
  world = geodetic.local_to_world(
      points,
      axes[None],
      origin[None],
      geodetic.ecef_to_world_matrix(world_to_ecef),
  )
  np.testing.assert_allclose(
      world, [[[1.0, 2.0, -2.0], [0.0, 0.0, -5.0]]], atol=1e-8
  )


def test_load_world_to_ecef_of_the_sample(tmp_path):
  meta = tmp_path / "meta.json"
  matrix = np.eye(4)
  matrix[:3, 3] = [1.0, 2.0, 3.0]
  meta.write_text(json.dumps({"world_to_ecef": matrix.tolist()}))
  np.testing.assert_array_equal(geodetic.load_world_to_ecef(str(meta)), matrix)


@pytest.mark.parametrize(
    "payload, message",
    [
        ("[1, 2", "not a JSON file"),
        ('{"ecef_to_aerial": []}', "missing field 'world_to_ecef'"),
        ('{"world_to_ecef": [[1, 0], [0, 1]]}', "must be 4x4"),
        (
            '{"world_to_ecef": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[1,0,0,1]]}',
            "last row",
        ),
        (
            '{"world_to_ecef": [[0,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}',
            "singular",
        ),
    ],
)
def test_bad_meta_names_file_and_field(tmp_path, payload, message):
  meta = tmp_path / "meta.json"
  meta.write_text(payload)
  with pytest.raises(ValueError, match=rf"meta.json: .*{message}"):
    geodetic.load_world_to_ecef(str(meta))
