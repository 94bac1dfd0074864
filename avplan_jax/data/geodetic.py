"""Local geodetic frames -> ECEF -> the dataset's world frame (host, float64).

The L5 semantic map stores every element in its own local Cartesian frame, a
`GeoFrame`: an origin on the WGS84 ellipsoid (latitude, longitude, optional
altitude) and a bearing. Following the comments of the published
`road_network.proto`:

* the frame's z axis is "up" (the ellipsoid normal at the origin's latitude);
* with bearing 0 the frame is East-North-Up; the bearing is the angle swept
  CLOCKWISE from true North onto the frame's y axis (90 deg: y points East), so
  `x = cos(b) east - sin(b) north` and `y = sin(b) east + cos(b) north`;
* the origin is the geodetic point (lat, lng, alt) converted to ECEF.

A dataset's `meta.json` holds `world_to_ecef`, a 4x4 affine matrix; its inverse
brings ECEF points into the world frame that the zarr's poses use.

Everything here is numpy float64: ECEF coordinates are ~6.4e6 m, so float32
(JAX's default) would lose the centimetres the map is stored with.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pyproj


@functools.lru_cache(maxsize=1)
def _geodetic_to_geocentric() -> pyproj.Transformer:
  # WGS84 3-D geographic (EPSG:4979) -> WGS84 geocentric, i.e. ECEF (EPSG:4978).
  return pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


def geodetic_to_ecef(lat_deg, lng_deg, alt_m) -> np.ndarray:
  """WGS84 geodetic points -> ECEF.

  Args:
    lat_deg, lng_deg: (...) latitude and longitude [deg].
    alt_m: (...) height above the ellipsoid [m], broadcastable to lat_deg.

  Returns:
    (..., 3) ECEF coordinates [m].
  """
  lat, lng, alt = np.broadcast_arrays(
      np.asarray(lat_deg, np.float64),
      np.asarray(lng_deg, np.float64),
      np.asarray(alt_m, np.float64),
  )
  x, y, z = _geodetic_to_geocentric().transform(lng, lat, alt)
  return np.stack([np.asarray(x), np.asarray(y), np.asarray(z)], axis=-1)


def local_frame_axes(lat_deg, lng_deg, bearing_deg) -> np.ndarray:
  """Axes of a local geodetic frame, expressed in ECEF.

  Args:
    lat_deg, lng_deg, bearing_deg: (...) frame origin and bearing [deg].

  Returns:
    (..., 3, 3) rotation whose columns are the frame's x, y, z axes in ECEF, so
    that `ecef_offset = axes @ local_point`.
  """
  lat, lng, bearing = (
      np.radians(np.asarray(v, np.float64))
      for v in (lat_deg, lng_deg, bearing_deg)
  )
  lat, lng, bearing = np.broadcast_arrays(lat, lng, bearing)
  zero = np.zeros_like(lat)
  east = np.stack([-np.sin(lng), np.cos(lng), zero], axis=-1)
  north = np.stack(
      [-np.sin(lat) * np.cos(lng), -np.sin(lat) * np.sin(lng), np.cos(lat)],
      axis=-1,
  )
  up = np.stack(
      [np.cos(lat) * np.cos(lng), np.cos(lat) * np.sin(lng), np.sin(lat)],
      axis=-1,
  )
  cos_b, sin_b = np.cos(bearing)[..., None], np.sin(bearing)[..., None]
  x_axis = cos_b * east - sin_b * north
  y_axis = sin_b * east + cos_b * north
  return np.stack([x_axis, y_axis, up], axis=-1)


def ecef_to_world_matrix(
    world_to_ecef, source: str = "world_to_ecef"
) -> np.ndarray:
  """Inverts a dataset's 4x4 `world_to_ecef` affine matrix.

  Args:
    world_to_ecef: (4, 4) affine matrix (last row 0, 0, 0, 1).
    source: where the matrix came from, for error messages.

  Returns:
    (4, 4) float64 ECEF -> world affine matrix.
  """
  matrix = np.asarray(world_to_ecef, np.float64)
  if matrix.shape != (4, 4):
    raise ValueError(
        f"{source}: world_to_ecef must be 4x4, got shape {matrix.shape}"
    )
  if not np.isfinite(matrix).all():
    raise ValueError(f"{source}: world_to_ecef has non-finite entries")
  if not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0]):
    raise ValueError(
        f"{source}: world_to_ecef last row must be (0, 0, 0, 1), "
        f"got {matrix[3].tolist()}"
    )
  if abs(np.linalg.det(matrix[:3, :3])) < 1e-6:
    raise ValueError(f"{source}: world_to_ecef is singular")
  return np.linalg.inv(matrix)


def load_world_to_ecef(meta_path: str) -> np.ndarray:
  """(4, 4) `world_to_ecef` from a dataset's `meta.json`; errors name the file."""
  try:
    with open(meta_path) as f:
      meta = json.load(f)
  except json.JSONDecodeError as e:
    raise ValueError(f"{meta_path}: not a JSON file ({e})") from e
  if not isinstance(meta, dict) or "world_to_ecef" not in meta:
    raise ValueError(f"{meta_path}: missing field 'world_to_ecef'")
  try:
    matrix = np.asarray(meta["world_to_ecef"], np.float64)
  except (TypeError, ValueError) as e:
    raise ValueError(
        f"{meta_path}: world_to_ecef is not a numeric matrix ({e})"
    ) from e
  ecef_to_world_matrix(matrix, source=meta_path)  # validates
  return matrix


def local_to_world(
    points_local, frame_axes, frame_origin_ecef, ecef_to_world
) -> np.ndarray:
  """Points in local geodetic frames -> world frame.

  Args:
    points_local: (..., N, 3) points [m] in their element's local frame.
    frame_axes: (..., 3, 3) `local_frame_axes` of each element's frame.
    frame_origin_ecef: (..., 3) ECEF origin of each element's frame.
    ecef_to_world: (4, 4) affine matrix.

  Returns:
    (..., N, 3) world-frame points [m].
  """
  ecef = (
      np.einsum("...ij,...nj->...ni", frame_axes, points_local)
      + frame_origin_ecef[..., None, :]
  )
  return ecef @ ecef_to_world[:3, :3].T + ecef_to_world[:3, 3]
