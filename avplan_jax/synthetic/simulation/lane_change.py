"""Lane changes of the expert ego on streets with several lanes per direction.

When a change begins (at speed, towards the route, into safe gaps): `begin`;
how the ego and its body move over (a quintic lateral offset; on both lanes
until done): `lateral_offset`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic import counter_random
from avplan_jax.synthetic.simulation import expert
from avplan_jax.synthetic.traffic import leaders
from avplan_jax.synthetic.traffic import network as net_lib
from avplan_jax.synthetic.traffic import vehicles

DURATION_S = (3.0, 5.0)  # a change takes this long at a steady speed
MIN_LENGTH_M = 20.0  # the shortest path over which the body moves across
MIN_SPEED_MPS = 5.0
ENTRY_CLEAR_M = 10.0  # rear this far past the lane's start
END_MARGIN_M = 8.0  # front done this far before the stop line
# Chance per second of beginning a change: behind a slow leader (slower than
# SLOW_FRACTION of the desired speed, nearer than SLOW_GAP_M), and otherwise.
PASS_HAZARD = 1.0
OTHER_HAZARD = 0.25
SLOW_FRACTION = 0.8
SLOW_GAP_M = 60.0
# Gaps accepted on the target lane: MIN_GAP_M, and at least this headway plus
# CLOSING_S of the closing speed (front: ego to leader; back: follower to ego).
MIN_GAP_M = 8.0
HEADWAY_S = 1.0
CLOSING_S = 3.0
BETTER_GAP_M = 15.0  # passing: the new leader this much farther, or
BETTER_SPEED_MPS = 1.5  # this much faster
LEFT_PREFERENCE = 0.6  # passing on either side: the left lane this often
_STREAM = 61


@dataclasses.dataclass
class LaneChanges:
  """The lane change of each scene's ego (S,) arrays; state of a batch.

  Attributes:
    origin: int32 lane the ego is leaving, -1 when not changing.
    start_s: arc length where the change began [m].
    length: path length of the change [m].
    width: offset of the old lane's centre from the new one's, left positive
      (where the body starts) [m].
    count: int32 changes begun in the scene (keys their draws).
    cum_weights: `expert.route_cum_weights` of the network.
    step_draws: (T, S) the uniforms deciding at each step whether a change
      begins, drawn at once (hashing a few values per step costs far more).
  """

  origin: np.ndarray
  start_s: np.ndarray
  length: np.ndarray
  width: np.ndarray
  count: np.ndarray
  cum_weights: np.ndarray
  step_draws: np.ndarray


def no_changes(
    network: net_lib.LaneNetwork, scene_key: np.ndarray, num_steps: int
) -> LaneChanges:
  """The state of the egos of scenes with keys (S,) driving in their lanes,
  for a simulation of `num_steps` steps."""
  num_scenes = len(scene_key)
  return LaneChanges(
      origin=np.full(num_scenes, -1, np.int32),
      start_s=np.zeros(num_scenes),
      length=np.ones(num_scenes),
      width=np.zeros(num_scenes),
      count=np.zeros(num_scenes, np.int32),
      cum_weights=expert.route_cum_weights(network),
      step_draws=_step_draws(scene_key, np.arange(num_steps)),
  )


def _step_draws(scene_key: np.ndarray, steps: np.ndarray) -> np.ndarray:
  """(T, S) uniforms of steps (T,) for scenes with keys (S,)."""
  return counter_random.uniform(scene_key[None], _STREAM, steps[:, None], 0)


def lateral_offset(changes: LaneChanges, s: np.ndarray):
  """(offset (S,), slope (S,)) of the egos at arc lengths s (S,): left of
  their lane's centre [m], and its change per metre along the lane.

  How. In lane coordinates the ego moves to the target lane at once: the target
  lane's leader, lights and junction rules apply from then on. Its body moves
  over smoothly: a lateral offset from the old lane's centre to the new one's
  fades out along a quintic over the change's length (speed times a duration of
  `DURATION_S`, at least `MIN_LENGTH_M`), and the body turns with the slope of
  that path. Until the change is complete the ego is on both lanes: it keeps
  behind the vehicle ahead on the lane it leaves, and the vehicle behind it
  there keeps behind it (`leaders.find_leaders`), so it overlaps nobody on
  either lane. Street lanes side by side share their ends, so an arc length
  means the same place on both.
  """
  p = np.minimum(np.maximum((s - changes.start_s) / changes.length, 0.0), 1.0)
  # Quintic smoothstep: no jump in lateral speed or acceleration at its ends.
  q = p * p * p * (10.0 - 15.0 * p + 6.0 * p * p)
  dq = 30.0 * p * p * (1.0 - p) * (1.0 - p)
  changing = changes.origin >= 0
  return (
      np.where(changing, changes.width * (1.0 - q), 0.0),
      np.where(changing, -changes.width * dq / changes.length, 0.0),
  )


def finish(changes: LaneChanges, veh: vehicles.Vehicles) -> None:
  """Ends the changes whose egos (rows 0..S-1) have come across, in place."""
  num_scenes = len(changes.origin)
  done = veh.s[:num_scenes] - changes.start_s >= changes.length
  changes.origin[done] = -1


def follow_route(
    network: net_lib.LaneNetwork,
    lanes: np.ndarray,
    new_lane: int,
    key: int,
    cum_weights: np.ndarray,
):
  """The ego's remaining lanes (m,) (current lane first) redone from
  `new_lane`, the lane beside the current one.

  At each junction the new lanes make the same movement as far as the lanes
  allow (the lanes of one approach allow different movements), then the
  expert's own choices (keyed by `key`) take over. None if the new lane cannot
  make the next junction's movement.
  """
  out = [int(new_lane)]
  i = 1
  while len(out) < len(lanes) and i < len(lanes):
    movement = network.movement[lanes[i]]
    options = network.successors[out[-1]]
    same = [c for c in options if c >= 0 and network.movement[c] == movement]
    if network.kind[lanes[i]] != cm.CONNECTOR or not same:
      if i == 1:
        return None
      break
    out.append(int(same[0]))
    out.append(int(network.successors[same[0], 0]))
    i += 2
  if len(out) < len(lanes):
    rest = expert.plan_route(network, key, out[-1], cum_weights)
    out.extend(int(lane) for lane in rest[1 : 1 + len(lanes) - len(out)])
  return np.array(out[: len(lanes)], np.int32)


def _side_gaps(veh, positions, network, scene, lane, s, half, v):
  """Front and back gaps (n,) [m] and the speeds of the vehicles bounding them
  for egos (scene, s, half length, speed) (n,) moving onto `lane` (n,).

  The back gap also counts the last vehicle on each lane leading into `lane`.
  """
  ahead = positions.first_after(scene, lane, s)
  a = np.maximum(ahead, 0)
  front = np.where(
      ahead >= 0, veh.s[a] - 0.5 * veh.length[a] - s - half, np.inf
  )
  front_speed = np.where(ahead >= 0, veh.v[a], np.inf)
  behind = positions.last_before(scene, lane, s)
  b = np.maximum(behind, 0)
  back = np.where(
      behind >= 0, s - half - veh.s[b] - 0.5 * veh.length[b], np.inf
  )
  back_speed = np.where(behind >= 0, veh.v[b], 0.0)
  preds = network.predecessors[lane]
  for k in range(preds.shape[1]):
    pred_length = network.length[np.maximum(preds[:, k], 0)]
    tail = positions.last_before(scene, preds[:, k], pred_length + 1.0)
    t = np.maximum(tail, 0)
    gap = s - half + pred_length - veh.s[t] - 0.5 * veh.length[t]
    closer = (tail >= 0) & (gap < back)
    back = np.where(closer, gap, back)
    back_speed = np.where(closer, veh.v[t], back_speed)
  return front, front_speed, back, back_speed


def begin(
    veh: vehicles.Vehicles,
    context: vehicles.TrafficContext,
    positions: leaders.LanePositions,
    step: int,
) -> bool:
  """Begins the egos' lane changes due at `step` (see below);
  updates their routes, the planned routes and `context.lane_changes` in
  place. Returns whether any began (the lane positions are then stale).

  When. On a street lane with a lane beside it in the same direction, the ego
  begins a change at random moments: often while a slower vehicle ahead holds it
  back (to pass it), now and then without one (drivers also move over to get
  ready for a turn, or for no visible reason). Only:

  * at speed (not crawling in a queue), once its rear is well into the lane and
    early enough that the change ends well before the stop line (lights and
    right of way at the junction ahead are those of the lane it ends in);
  * to a lane from which the route's next junction movement can be made (the
    rest of the route keeps the same movements as far as the lanes allow, then
    the expert's own choices take over);
  * when the gaps on the target lane are safe: to the vehicle ahead, to the one
    behind (and to one just coming onto the lane from the junction behind),
    with room for a closing speed; when passing, the new lane must also be
    clearly better (a farther or faster leader).
  """
  changes, network = context.lane_changes, context.network
  num_scenes = context.num_scenes
  ego = np.arange(num_scenes)
  lane, s, v = veh.route[:num_scenes, 0], veh.s[:num_scenes], veh.v[:num_scenes]
  half = 0.5 * veh.length[:num_scenes]
  key = context.scene_key
  remaining = network.length[lane] - s - half
  left, right = network.left_neighbour[lane], network.right_neighbour[lane]
  # Most steps no ego can begin (checked cheaply first: this runs every step).
  u = (
      changes.step_draws[step]
      if step < len(changes.step_draws)
      else _step_draws(key, np.array([step]))[0]
  )
  maybe = (
      (u < PASS_HAZARD * vehicles.DT)
      & (changes.origin < 0)
      & (network.kind[lane] == cm.SEGMENT)
      & (v > MIN_SPEED_MPS)
      & (s - half > ENTRY_CLEAR_M)
      & (remaining > MIN_LENGTH_M + END_MARGIN_M)
      & ((left >= 0) | (right >= 0))
  )
  if not maybe.any():
    return False
  duration = DURATION_S[0] + (DURATION_S[1] - DURATION_S[0]) * (
      counter_random.uniform(key, _STREAM, changes.count, 2)
  )
  length = np.maximum(v * duration, MIN_LENGTH_M)
  ahead = positions.first_after(ego, lane, s)
  a = np.maximum(ahead, 0)
  gap = np.where(ahead >= 0, veh.s[a] - 0.5 * veh.length[a] - s - half, np.inf)
  lead_speed = np.where(ahead >= 0, veh.v[a], np.inf)
  desired = np.minimum(
      veh.speed_factor[:num_scenes] * network.speed_limit[lane],
      veh.speed_cap[:num_scenes],
  )  # `vehicles.desired_speed`
  slow = (gap < SLOW_GAP_M) & (lead_speed < SLOW_FRACTION * desired)
  hazard = np.where(slow, PASS_HAZARD, OTHER_HAZARD)
  go = maybe & (remaining > length + END_MARGIN_M) & (u < hazard * vehicles.DT)
  rows = np.flatnonzero(go)
  if len(rows) == 0:
    return False
  ok, front_gap = [], []
  for side in (left, right):
    target = side[rows]
    front, front_speed, back, back_speed = _side_gaps(
        veh,
        positions,
        network,
        rows,
        np.maximum(target, 0),
        s[rows],
        half[rows],
        v[rows],
    )
    safe = (
        (target >= 0)
        & (
            front
            > np.maximum(
                MIN_GAP_M,
                HEADWAY_S * v[rows] + CLOSING_S * (v[rows] - front_speed),
            )
        )
        & (
            back
            > np.maximum(
                MIN_GAP_M,
                HEADWAY_S * back_speed + CLOSING_S * (back_speed - v[rows]),
            )
        )
    )
    better = (front > gap[rows] + BETTER_GAP_M) | (
        front_speed > lead_speed[rows] + BETTER_SPEED_MPS
    )
    ok.append(safe & (better | ~slow[rows]))
    front_gap.append(front)
  prefer_left = counter_random.uniform(key[rows], _STREAM, step, 1) < (
      LEFT_PREFERENCE
  )
  began = False
  for i, e in enumerate(rows):
    if ok[0][i] and ok[1][i]:
      sides = (0, 1) if prefer_left[i] else (1, 0)
    else:
      sides = [k for k in (0, 1) if ok[k][i]]
    for k in sides:
      target = int((left, right)[k][e])
      following = context.ego_route_next[e]
      lanes = np.concatenate([veh.route[e], context.ego_route[e, following:]])
      route_key = int(
          counter_random.hash_keys(key[e], _STREAM, changes.count[e], 3)
          & np.uint64(0x7FFFFFFF)
      )
      new = follow_route(network, lanes, target, route_key, changes.cum_weights)
      if new is None:
        continue
      # Where the body starts: the old lane's centre, right of the new lane's
      # when moving left.
      across = 0.5 * (network.width[lane[e]] + network.width[target])
      changes.width[e] = -across if k == 0 else across
      changes.origin[e] = lane[e]
      changes.start_s[e] = s[e]
      changes.length[e] = length[e]
      changes.count[e] += 1
      veh.route[e] = new[: vehicles.ROUTE]
      context.ego_route[e, following:] = new[vehicles.ROUTE :]
      veh.granted[e], veh.wait_since[e], veh.halted[e] = -1, -1, False
      began = True
      break
  return began
