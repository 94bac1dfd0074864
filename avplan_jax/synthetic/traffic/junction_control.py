"""Junction rights of way: grants to pass a stop line, stop-sign halts, lights.

Junctions are collision-free by construction: a vehicle may pass the stop line at
the end of its lane only with a *grant* for the connector it takes, and a grant is
given only when (a) its light allows it (green, or yellow too late to stop), (b)
it has halted at a stop sign if it has one, (c) no conflicting connector is
occupied or granted, (d) no vehicle of higher priority approaches a connector it
must yield to within its accepted gap, (e) the exit lane has room, and (f) no
conflicting request precedes it (higher rank, or equal rank and asked earlier),
whether that request can be granted yet or not. An ungranted
vehicle is held at its stop line. Red revokes a grant not yet used.
"""

from __future__ import annotations

import numpy as np

from avplan_jax.synthetic.traffic import agent_types
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.traffic import leaders
from avplan_jax.synthetic.traffic import vehicles

STOP_SIGN_SPEED = 0.3  # [m/s] counts as halted
AT_LINE_M = 3.0  # a front bumper this close to its stop line is at the line
WAITING_SPEED = 0.5  # [m/s] a left turner this slow at the line is waiting
# A vehicle asks for a grant within its comfortable stopping distance plus
# REQUEST_HEADWAY_S of travel plus REQUEST_MARGIN_M.
REQUEST_HEADWAY_S = 1.5
REQUEST_MARGIN_M = 6.0
# Approaching vehicles this far from their line count against yield gaps.
YIELD_HORIZON_M = 80.0
MIN_ETA_SPEED = 1.0  # [m/s] arrival times assume at least this speed
# The exit lane has room when its last vehicle's tail is the asking vehicle's
# length plus EXIT_ROOM_M ahead, or when it moves faster than EXIT_MOVING_SPEED.
EXIT_ROOM_M = 2.0
EXIT_MOVING_SPEED = 2.0  # [m/s]
HOLD_MARGIN_M = 0.05  # an ungranted vehicle is held this far before its line


def is_long(kind: np.ndarray) -> np.ndarray:
  """(...) bool kinds whose swept path needs the `conflict_long` rules."""
  return (kind == agent_types.TRUCK) | (kind == agent_types.BUS)


def _occupancy(veh: vehicles.Vehicles, context: vehicles.TrafficContext):
  """(S * NL,) bool flat (scene, lane) connectors holding a vehicle, its tail, or
  a grant; and the same for long vehicles only."""
  network = context.network
  num_lanes = network.num_lanes
  occupied = np.zeros(context.num_scenes * num_lanes, bool)
  occupied_long = np.zeros_like(occupied)
  row = veh.scene * num_lanes
  lane = veh.route[:, 0]
  prev = np.maximum(veh.prev_lane, 0)
  on = network.kind.take(lane) == cm.CONNECTOR
  tail = (
      (veh.prev_lane >= 0)
      & (veh.s < 0.5 * veh.length)
      & (network.kind.take(prev) == cm.CONNECTOR)
  )
  held = veh.granted >= 0
  long = is_long(veh.kind)
  for where, lanes in ((on, lane), (tail, prev), (held, veh.granted)):
    cells = (row + lanes)[where]
    occupied[cells] = True
    occupied_long[cells[long[where]]] = True
  return occupied, occupied_long


def junction_control(
    veh: vehicles.Vehicles,
    context: vehicles.TrafficContext,
    colours: np.ndarray,
    positions: leaders.LanePositions,
    leader_gap: np.ndarray,
    step: int,
):
  """Updates grants and stop-sign halts; returns the stop-line constraint.

  Args:
    veh: the vehicles (grants, halts and request times are updated in place).
    context: batch constants.
    colours: (S, NT) light colours now.
    positions: `LanePositions` of the vehicles.
    leader_gap: (N,) gap to the vehicle ahead (only the first vehicle of a queue,
      whose leader has passed the line, asks for a grant).
    step: simulation step (orders simultaneous requests first-come first-served).

  Returns:
    stop_gap: (N,) front bumper to the point the vehicle must stop at, inf if
      free to go; reason: (N,) int8 LIGHT / JUNCTION / STOP_SIGN of that stop;
      hold: (N,) path metres the vehicle may not move beyond this step.
  """
  network = context.network
  num_lanes = network.num_lanes
  n = len(veh.s)
  scene = veh.scene
  lane, nxt = veh.route[:, 0], veh.route[:, 1]
  front_to_line = network.length.take(lane) - veh.s - 0.5 * veh.length
  # Vehicles whose front is past the line are in the junction (with a grant).
  approaching = (network.kind.take(lane) == cm.SEGMENT) & (front_to_line > 0.0)
  v = veh.v
  light = network.light.take(lane)
  has_light = light >= 0
  colour = np.where(
      has_light,
      colours.reshape(-1).take(scene * colours.shape[1] + np.maximum(light, 0)),
      cm.GREEN,
  )
  can_stop = front_to_line > v * v / (2.0 * vehicles.YELLOW_DECELERATION)
  # A left turner waiting at the line for oncoming traffic turns on yellow, once
  # the oncoming vehicles stop (as it would from inside the junction in reality).
  waiting_left = (
      (network.movement.take(nxt) == cm.LEFT)
      & (v < WAITING_SPEED)
      & (front_to_line < AT_LINE_M)
  )
  light_stops = (
      approaching
      & has_light
      & (
          (colour == cm.RED)
          | ((colour == cm.YELLOW) & can_stop & ~waiting_left)
      )
  )

  # A grant not yet used is withdrawn when the light says stop.
  revoke = light_stops & (veh.granted == nxt)
  veh.granted[revoke] = -1

  stop_sign = approaching & network.stop_sign.take(lane)
  halt_now = stop_sign & (v < STOP_SIGN_SPEED) & (front_to_line < AT_LINE_M)
  veh.halted |= halt_now
  request_distance = (
      v * v / (2.0 * veh.comfort_decel)
      + REQUEST_HEADWAY_S * v
      + REQUEST_MARGIN_M
  )
  waiting = approaching & (veh.granted != nxt)
  first_in_queue = leader_gap > front_to_line
  in_window = waiting & (front_to_line < request_distance) & first_in_queue
  new_request = in_window & (veh.wait_since < 0)
  veh.wait_since[new_request] = step
  allowed = in_window & ~light_stops & (~stop_sign | veh.halted)

  pending = vehicles.nonzero_indices(allowed)
  if len(pending):
    occupied, occupied_long = _occupancy(veh, context)
    eta = np.full(occupied.shape, np.inf)
    intending = (
        approaching
        & ~light_stops
        & ~stop_sign
        & (front_to_line < YIELD_HORIZON_M)
    )
    idx = vehicles.nonzero_indices(intending)
    np.minimum.at(
        eta,
        scene.take(idx) * num_lanes + nxt.take(idx),
        np.maximum(front_to_line.take(idx), 0.0)
        / np.maximum(v.take(idx), MIN_ETA_SPEED),
    )
    p_lane, p_scene = nxt.take(pending), scene.take(pending)
    p_row = (p_scene * num_lanes)[:, None]
    p_long = is_long(veh.kind.take(pending))

    def any_listed(lists, table, test=None):
      """Any entry of the flat (scene, lane) table at the listed lanes (m, K).

      test(values) picks the entries that count (all true ones if None); with
      table None, test(cells) does the lookup itself.
      """
      cells = p_row + np.maximum(lists, 0)
      if table is None:
        hit = test(cells)
      else:
        values = table.take(cells)
        hit = values if test is None else test(values)
      return (hit & (lists >= 0)).any(axis=1)

    normal_list = network.conflict_list.take(p_lane, axis=0)
    long_list = network.conflict_long_list.take(p_lane, axis=0)
    # The long-vehicle conflicts hold against long vehicles, or against anyone
    # when the asking vehicle is long itself (the long tables are subsets of
    # the others, so one lookup per lane does).
    long_rows = p_long[:, None]
    blocked = any_listed(normal_list, occupied)
    blocked |= any_listed(
        long_list,
        None,
        lambda cells: np.where(
            long_rows, occupied.take(cells), occupied_long.take(cells)
        ),
    )
    accepted = veh.gap_acceptance.take(pending)[:, None]
    blocked |= any_listed(
        network.yields_list.take(p_lane, axis=0),
        eta,
        lambda values: values < accepted,
    )
    exit_lane = veh.route[pending, 2]
    first = positions.first_on_lane(p_scene, exit_lane)
    f = np.maximum(first, 0)
    room = (first < 0) | (
        veh.s.take(f) - 0.5 * veh.length.take(f)
        > veh.length.take(pending) + EXIT_ROOM_M
    )
    room |= (first >= 0) & (veh.v.take(f) > EXIT_MOVING_SPEED)
    # Every allowed request, blocked or not, holds its place in the order: a
    # vehicle of higher rank, or of equal rank that asked earlier, goes first, so
    # a stream of followers cannot starve a waiting crossing vehicle.
    order = np.lexsort(
        (
            pending,
            veh.wait_since.take(pending),
            -network.priority_rank.take(p_lane),
        )
    )
    place = np.empty(len(pending), np.int64)
    place[order] = np.arange(len(pending))
    best = np.full(occupied.shape, len(pending))  # best place asking per lane
    best_long = best.copy()
    cells = p_scene * num_lanes + p_lane
    np.minimum.at(best, cells, place)
    np.minimum.at(best_long, cells[p_long], place[p_long])
    ahead = lambda values: values < place[:, None]
    preceded = any_listed(normal_list, best, ahead)
    preceded |= any_listed(
        long_list,
        None,
        lambda cells: np.where(
            long_rows, best.take(cells), best_long.take(cells)
        )
        < place[:, None],
    )
    winners = pending[~blocked & room & ~preceded]
    veh.granted[winners] = nxt.take(winners)

  ungranted = approaching & (veh.granted != nxt)
  stop_gap = np.full(n, np.inf)
  reason = np.full(n, vehicles.JUNCTION, np.int8)
  reason[light_stops] = vehicles.LIGHT
  reason[stop_sign] = (
      vehicles.STOP_SIGN
  )  # the stop and the wait for a gap after it
  binding = ungranted & (in_window | light_stops | (stop_sign & ~veh.halted))
  stop_gap[binding] = front_to_line[binding] - vehicles.STOP_MARGIN_M
  # Held at the line whatever the distance (the hard guarantee of the docstring).
  hold = np.where(ungranted, front_to_line - HOLD_MARGIN_M, np.inf)
  return stop_gap, reason, hold
