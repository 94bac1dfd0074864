"""Vehicle traffic: one simulation step of every vehicle of a batch of scenes.

Every vehicle (cars, vans, trucks, buses, cyclists and the ego) lives in lane
coordinates (`vehicles.py`). Its longitudinal model is the Intelligent Driver
Model (`idm.py`) against the most restrictive of: the vehicle ahead along the
route (`leaders.py`), a stop line it may not pass (`junction_control.py`), and a
crosswalk with a pedestrian who has not yet crossed its lane (`crosswalks.py`).
New vehicles arrive from outside the simulated region (`arrivals.py`).
"""

from __future__ import annotations

import numpy as np

from avplan_jax.synthetic.traffic import arrivals
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.traffic import crosswalks
from avplan_jax.synthetic.traffic import idm
from avplan_jax.synthetic.traffic import junction_control
from avplan_jax.synthetic.traffic import leaders
from avplan_jax.synthetic.traffic import vehicles


def step_vehicles(
    veh: vehicles.Vehicles,
    context: vehicles.TrafficContext,
    colours: np.ndarray,
    hull: tuple[np.ndarray, np.ndarray],
    step: int,
    positions: leaders.LanePositions,
    offsets: np.ndarray,
    table,
) -> vehicles.Vehicles:
  """Vehicles after DT (junctions, IDM, next lanes); leavers are dropped."""
  network = context.network
  gap, leader_speed, _ = leaders.find_leaders(veh, context, positions, offsets)
  stop_gap, stop_reason, hold = junction_control.junction_control(
      veh, context, colours, positions, gap, step
  )
  cross_gap = crosswalks.crosswalk_stops(veh, table, hull[0], hull[1], network)
  target = idm.anticipated_target(veh, network, offsets)
  # The leader, the stop line and the crosswalk, in one pass.
  obstacle_speed = np.zeros((3, len(gap)))
  obstacle_speed[0] = leader_speed
  leader_term, line_term, crossing_term = idm.idm_interaction(
      veh,
      np.stack([gap, stop_gap, cross_gap]),
      obstacle_speed,
      stop_point=np.array([[False], [True], [True]]),
  )
  strongest = np.minimum(np.minimum(leader_term, line_term), crossing_term)
  accel = idm.free_acceleration(veh, target) + strongest
  binding = strongest < -0.05
  # The first of the equally strongest terms names the reason.
  veh.reason[:] = np.where(
      ~binding,
      vehicles.FREE,
      np.where(
          leader_term == strongest,
          vehicles.LEADER,
          np.where(line_term == strongest, stop_reason, vehicles.PEDESTRIAN),
      ),
  )

  limit = np.minimum(
      np.minimum(gap - 0.3, hold), cross_gap + vehicles.STOP_MARGIN_M - 0.3
  )
  limit_speed = np.where(
      gap - 0.3 <= np.minimum(hold, cross_gap), leader_speed, 0.0
  )
  veh.s[:], veh.v[:], veh.accel[:] = idm.advance(veh, accel, limit, limit_speed)
  return _leave_finished_lanes(veh, context)


def _leave_finished_lanes(
    veh: vehicles.Vehicles, context: vehicles.TrafficContext
) -> vehicles.Vehicles:
  network = context.network
  gone = np.zeros(len(veh), bool)
  for _ in range(2):  # at most one lane per step in practice; two to be safe
    length = network.length.take(veh.route[:, 0])
    done = vehicles.nonzero_indices(veh.s >= length)
    if len(done) == 0:
      break
    veh.s[done] -= length[done]
    veh.prev_lane[done] = veh.route[done, 0]
    veh.route[done, :-1] = veh.route[done, 1:]
    scene, slot = veh.scene[done], veh.slot[done]
    ego = slot == 0
    new_lane = arrivals.choose_successors(
        context, scene, slot, veh.route[done, -2], veh.choices[done]
    )
    ego_next = context.ego_route_next[scene]
    ego_lane = context.ego_route[
        scene, np.minimum(ego_next, context.ego_route.shape[1] - 1)
    ]
    planned = ego & (ego_next < context.ego_route.shape[1])
    new_lane = np.where(planned, ego_lane, new_lane)
    context.ego_route_next[scene[ego]] += 1
    veh.route[done, -1] = new_lane
    veh.choices[done] += 1
    entered_segment = network.kind[veh.route[done, 0]] == cm.SEGMENT
    veh.granted[done[entered_segment]] = -1
    veh.halted[done[entered_segment]] = False
    veh.wait_since[done[entered_segment]] = -1
    gone[done] |= ~context.region[scene, veh.route[done, 0]] & ~ego
  return vehicles.select(veh, ~gone) if gone.any() else veh
