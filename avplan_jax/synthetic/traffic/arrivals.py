"""Vehicle creation: arrivals at the entry lanes, sizes, habits and routes.

Everything drawn for a vehicle depends only on its (scene, slot) keys
(`counter_random`), never on the batch or on when it is drawn.
"""

from __future__ import annotations

import numpy as np

from avplan_jax.synthetic.traffic import agent_types
from avplan_jax.synthetic import counter_random
from avplan_jax.synthetic.traffic import vehicles


def arrival_steps(
    scene_key: np.ndarray,
    entry_scene: np.ndarray,
    entry_lane: np.ndarray,
    arrival_rate: np.ndarray,
    num_steps: int,
) -> list[np.ndarray]:
  """For each step, the entries (E,) where a vehicle arrives at that step."""
  steps = np.arange(num_steps)[:, None]
  u = counter_random.uniform(
      scene_key[entry_scene][None],
      entry_lane[None],
      steps,
      vehicles.STREAM_ARRIVAL,
  )
  hits = u < arrival_rate[entry_scene][None] * vehicles.DT
  return [vehicles.nonzero_indices(row) for row in hits]


def new_vehicles(
    context: vehicles.TrafficContext,
    scene: np.ndarray,
    slot: np.ndarray,
    route: np.ndarray,
    s: np.ndarray,
    v: np.ndarray,
    kind: np.ndarray,
) -> vehicles.Vehicles:
  """n new vehicles in (scene, slot) (n,), drawing their sizes and habits.

  Everything drawn depends only on (scene, slot), never on the batch.
  Args: route (n, ROUTE), s, v, kind (n,).
  """
  n = len(slot)
  cells = context.draws.cells(scene, slot)
  draws = context.draws.params.reshape(-1, 10).take(cells, axis=0)
  u = lambda stream: draws[:, stream]
  low, high = agent_types.SIZE_LOW[kind], agent_types.SIZE_HIGH[kind]
  size = low + (high - low) * np.stack([u(0), u(1), u(2)], -1)
  cyclist = kind == agent_types.CYCLIST
  return vehicles.Vehicles(
      scene=np.asarray(scene, np.int64),
      slot=np.asarray(slot, np.int64),
      kind=np.asarray(kind, np.int8),
      route=np.asarray(route, np.int32),
      s=np.asarray(s, np.float64),
      v=np.asarray(v, np.float64),
      accel=np.zeros(n),
      length=size[:, 0],
      width=size[:, 1],
      height=size[:, 2],
      # Cyclists keep to the right edge of their lane (clipped to it when used).
      lateral=np.where(
          cyclist, -10.0, 0.12 * context.draws.lateral.reshape(-1).take(cells)
      ),
      speed_factor=0.85 + 0.3 * u(3),
      # Cyclists ride at 4-6.5 m/s whatever the limit.
      speed_cap=np.where(cyclist, 4.0 + 2.5 * u(9), np.inf),
      headway=1.0 + 0.8 * u(4),
      min_gap=1.8 + 1.2 * u(5),
      max_accel=np.where(cyclist, 0.8, 1.0 + 1.0 * u(6)),
      comfort_decel=1.6 + 1.2 * u(7),
      gap_acceptance=3.5 + 2.0 * u(8),
      response_time=np.zeros(n),
      prev_lane=np.full(n, -1, np.int32),
      granted=np.full(n, -1, np.int32),
      halted=np.zeros(n, bool),
      wait_since=np.full(n, -1, np.int32),
      choices=np.zeros(n, np.int32),
      reason=np.zeros(n, np.int8),
  )


def choose_successors(
    context: vehicles.TrafficContext,
    scene: np.ndarray,
    slot: np.ndarray,
    lane: np.ndarray,
    choices: np.ndarray,
) -> np.ndarray:
  """Random successor of `lane` (n,) for vehicles (scene, slot), by movement."""
  network = context.network
  table = context.draws.choice
  width = table.shape[2]
  column = np.asarray(choices) + vehicles.PLANNED_CHOICES
  tabled = (column >= 0) & (column < width)
  u = table.reshape(-1).take(
      context.draws.cells(scene, slot) * width
      + np.minimum(np.maximum(column, 0), width - 1)
  )
  if not tabled.all():  # a vehicle that changed lanes unusually often
    late = ~tabled
    u[late] = counter_random.uniform(
        context.scene_key[scene[late]],
        slot[late],
        choices[late],
        vehicles.STREAM_CHOICE,
    )
  # The pick: how many cumulative weights u reaches (column by column: numpy is
  # slow along a short axis).
  cum = network.successor_cum_weight.take(lane, axis=0)
  pick = np.zeros(len(u), np.int64)
  for k in range(cum.shape[1]):
    pick += u >= cum[:, k]
  pick = np.minimum(pick, network.successors.shape[1] - 1)
  return network.successors.reshape(-1).take(
      np.asarray(lane) * network.successors.shape[1] + pick
  )


def first_on_lanes(
    veh: vehicles.Vehicles, num_lanes: int, scene: np.ndarray, lane: np.ndarray
) -> np.ndarray:
  """(n,) index of the first vehicle on `lane` (n,) >= 0 of `scene` (n,), -1 if
  none.

  What `LanePositions(veh, num_lanes).first_on_lane` gives, sorting only the
  vehicles on the lanes asked about (a few entry lanes, when vehicles arrive).
  """
  group = veh.scene * num_lanes + veh.route[:, 0]
  asked = np.asarray(scene) * num_lanes + lane
  # A table of the asked (scene, lane) cells: what np.isin finds, without its
  # sorting (it is called a few times every step).
  marked = np.zeros(
      max(int(group.max(initial=0)), int(asked.max(initial=0))) + 1, bool
  )
  marked[asked] = True
  rows = marked.take(group).nonzero()[0]
  if len(rows) == 0:
    return np.full(np.shape(asked), -1)
  # Along each lane; equal keys keep their row order (as in LanePositions).
  rows = rows[
      np.argsort(group[rows] * vehicles.KEY_SPAN + veh.s[rows], kind="stable")
  ]
  on = group[rows]  # sorted, so the first of each lane is found by bisection
  pos = np.minimum(np.searchsorted(on, asked), len(on) - 1)
  return np.where(on.take(pos) == asked, rows.take(pos), -1)


def spawn_arrivals(
    veh: vehicles.Vehicles,
    context: vehicles.TrafficContext,
    next_slot: np.ndarray,
    step: int,
) -> vehicles.Vehicles:
  """The vehicles plus those arriving from outside the region at its entries
  (where the entry lane has room and no vehicle is on a connector into it)."""
  network = context.network
  arrives = context.arrivals[step] if step < len(context.arrivals) else []
  if len(arrives) == 0:
    return veh
  scene, lane = context.entry_scene[arrives], context.entry_lane[arrives]
  first = first_on_lanes(veh, network.num_lanes, scene, lane)
  f = np.maximum(first, 0)
  rear = np.where(first >= 0, veh.s[f] - 0.5 * veh.length[f], np.inf)
  room = rear > 18.0
  # Nor while a vehicle is about to enter the lane from a connector into it
  # (an entry lane may also be reached from inside the region).
  preds = network.predecessors.take(lane, axis=0)
  for k in range(preds.shape[1]):
    has = vehicles.nonzero_indices(room & (preds[:, k] >= 0))
    if len(has):
      room[has] &= (
          first_on_lanes(veh, network.num_lanes, scene[has], preds[has, k]) < 0
      )
  scene, lane, rear = scene[room], lane[room], rear[room]
  if len(scene) == 0:
    return veh
  rank = np.zeros(len(scene), int)
  for k in range(1, len(scene)):  # several arrivals in one scene at one step
    rank[k] = rank[k - 1] + 1 if scene[k] == scene[k - 1] else 0
  slot = next_slot[scene] + rank
  fits = slot < context.capacity[scene]
  scene, lane, slot, rear = scene[fits], lane[fits], slot[fits], rear[fits]
  if len(slot) == 0:
    return veh
  np.add.at(next_slot, scene, 1)
  kind = draw_kind(context, scene, slot, network.outermost[lane])
  route = plan_routes(context, scene, slot, lane)
  speed = np.minimum(
      0.8 * network.speed_limit[lane],
      np.sqrt(2.0 * 1.5 * np.maximum(np.minimum(rear, 100.0) - 12.0, 0.0)),
  )
  arrivals = new_vehicles(
      context, scene, slot, route, np.full(len(slot), 3.5), speed, kind
  )
  return vehicles.concatenate(veh, arrivals)


def draw_kind(
    context: vehicles.TrafficContext,
    scene: np.ndarray,
    slot: np.ndarray,
    outermost: np.ndarray,
) -> np.ndarray:
  """(n,) kinds of vehicles (scene, slot) (n,) from the traffic mix; cyclists
  only in kerb lanes (outermost (n,) bool)."""
  u = context.draws.kind.reshape(-1).take(context.draws.cells(scene, slot))
  cum = np.cumsum(agent_types.VEHICLE_MIX)
  kinds = np.array(agent_types.VEHICLE_KINDS, np.int8)[
      np.minimum((u[:, None] >= cum).sum(axis=1), len(cum) - 1)
  ]
  return np.where(
      (kinds == agent_types.CYCLIST) & ~outermost, agent_types.CAR, kinds
  ).astype(np.int8)


def plan_routes(
    context: vehicles.TrafficContext,
    scene: np.ndarray,
    slot: np.ndarray,
    lane: np.ndarray,
) -> np.ndarray:
  """(n, ROUTE) routes starting on `lane` (n,), choices keyed by (scene, slot)."""
  route = np.zeros((len(slot), vehicles.ROUTE), np.int32)
  route[:, 0] = lane
  for k in range(1, vehicles.ROUTE):
    route[:, k] = choose_successors(
        context, scene, slot, route[:, k - 1], np.full(len(slot), -k)
    )
  return route
