"""Longitudinal dynamics of the synthetic vehicles: IDM and the step of s and v.

IDM's terms are `physics/idm.py` (shared with closed loop's reactive agents);
here they are applied to `vehicles.Vehicles`, with the world's own rules: stop
points, speeds anticipated along the route, and the response lag of `advance`.
"""

from __future__ import annotations

import numpy as np

from avplan_jax.physics import idm as physics_idm
from avplan_jax.synthetic.traffic import network as net_lib
from avplan_jax.synthetic.traffic import vehicles


def idm_interaction(
    veh: vehicles.Vehicles,
    gap: np.ndarray,
    obstacle_speed: np.ndarray,
    stop_point=False,
) -> np.ndarray:
  """(..., N) IDM braking term -a (s*/s)^2 for obstacles at `gap` (..., N) [m].

  A vehicle comes to rest its jam gap behind a leader; for a stop point (a line,
  a crosswalk) it should rest at the point itself, so the jam gap is added.
  stop_point: bool, or (..., 1) bool per row of obstacles.
  """
  s_star = physics_idm.desired_gap(
      veh.v,
      obstacle_speed,
      min_gap=veh.min_gap,
      headway=veh.headway,
      max_accel=veh.max_accel,
      comfortable_brake=veh.comfort_decel,
      xp=np,
  )
  distance = np.where(stop_point, gap + veh.min_gap, gap)
  return physics_idm.interaction_term(
      s_star, distance, max_accel=veh.max_accel, min_distance=0.1, xp=np
  )


def free_acceleration(veh: vehicles.Vehicles, target: np.ndarray) -> np.ndarray:
  """(N,) IDM free-road term towards the target speed (N,) [m/s^2]."""
  return physics_idm.free_road_term(
      veh.v,
      target,
      max_accel=veh.max_accel,
      comfortable_brake=veh.comfort_decel,
      xp=np,
  )


def anticipated_target(
    veh: vehicles.Vehicles, network: net_lib.LaneNetwork, offsets: np.ndarray
) -> np.ndarray:
  """(N,) desired speed, lowered ahead of slower lanes (turns) on the route."""
  limits = network.speed_limit.take(veh.route)
  target = vehicles.desired_speed(veh, limits[:, 0])
  for k in range(1, vehicles.ROUTE):
    ahead = vehicles.desired_speed(veh, limits[:, k])
    distance = np.maximum(offsets[:, k] - 0.5 * veh.length, 0.0)
    target = np.minimum(
        target, np.sqrt(ahead**2 + 2.0 * veh.comfort_decel * distance)
    )
  return target


def advance(
    veh: vehicles.Vehicles,
    accel: np.ndarray,
    limit: np.ndarray,
    limit_speed: np.ndarray,
):
  """New (s, v, applied accel) after DT, never beyond `limit` (N,) path metres.

  limit_speed: speed to take when held at the limit (the leader's, or 0).
  """
  lagged = np.where(
      veh.response_time > 0,
      veh.accel
      + (accel - veh.accel)
      * np.minimum(1.0, vehicles.DT / np.maximum(veh.response_time, 1e-3)),
      accel,
  )
  # Emergencies skip the lag: humans stamp on the brake.
  applied = np.where(accel < -3.0, np.minimum(accel, lagged), lagged)
  applied = np.minimum(np.maximum(applied, -vehicles.MAX_DECELERATION), 3.0)
  v_new = np.maximum(veh.v + applied * vehicles.DT, 0.0)
  ds = 0.5 * (veh.v + v_new) * vehicles.DT
  held = ds > limit
  ds = np.where(held, np.maximum(limit, 0.0), ds)
  v_new = np.where(held, np.minimum(v_new, limit_speed), v_new)
  return veh.s + ds, v_new, (v_new - veh.v) / vehicles.DT
