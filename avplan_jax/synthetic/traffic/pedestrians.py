"""Pedestrians: walking the sidewalk network and crossing at crosswalks.

A pedestrian walks along an edge of `CityMap`'s pedestrian network (sidewalks
beside the kerb, corners, crosswalks), at arc length `u` from the edge's start
node, in direction +1 (towards the end node) or -1, with a lateral offset inside
the sidewalk. At a node it picks another edge at random. Before stepping onto a
crosswalk it waits for its walk signal (signalised junctions) and until no vehicle
is committed to the crossing (on it, or too close to stop); once on it, it walks
on and vehicles yield to it (`crosswalks.crosswalk_stops`). Some pedestrians stand
still (talking, waiting, window shopping).

Arrays are flat over a batch: M = S * P slots, slot p of scene s at s * P + p.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from avplan_jax import host_geometry
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic import counter_random

STREAM_TURN = 31
MAX_NODE_EDGES = 6


@dataclasses.dataclass
class PedestrianNetwork:
  """The pedestrian network as arrays. NE edges of three points, NN nodes.

  Attributes:
    points: (NE, 3, 2) edge polylines [m]; piece: (NE, 2) piece lengths [m].
    piece_heading: (NE, 2) direction of each piece [rad]; piece_normal:
      (NE, 2, 2) its unit normal to the left (tabled once: `edge_pose` would
      otherwise recompute them for every pedestrian at every frame).
    length: (NE,) [m]; ends: (NE, 2) start and end node.
    crosswalk: (NE,) crosswalk of a crossing edge, -1 otherwise.
    node_edges: (NN, MAX_NODE_EDGES) edges at each node, -1 padding.
    node_degree: (NN,) number of edges at each node.
  """

  points: np.ndarray
  piece: np.ndarray
  piece_heading: np.ndarray
  piece_normal: np.ndarray
  length: np.ndarray
  ends: np.ndarray
  crosswalk: np.ndarray
  node_edges: np.ndarray
  node_degree: np.ndarray


def build_pedestrian_network(city: cm.CityMap) -> PedestrianNetwork:
  points = city.ped_edge_points
  delta = np.diff(points, axis=1)  # (NE, 2, 2) the pieces
  piece = host_geometry.length_np(delta)
  heading = np.arctan2(delta[..., 1], delta[..., 0])
  normal = np.stack([-np.sin(heading), np.cos(heading)], -1)
  node_edges = np.full((len(city.ped_nodes), MAX_NODE_EDGES), -1, np.int32)
  degree = np.zeros(len(city.ped_nodes), np.int32)
  for e, (a, b) in enumerate(city.ped_edges):
    for node in (a, b):
      node_edges[node, degree[node]] = e
      degree[node] += 1
  return PedestrianNetwork(
      points=points,
      piece=piece,
      piece_heading=heading,
      piece_normal=normal,
      length=piece.sum(axis=1),
      ends=city.ped_edges,
      crosswalk=city.ped_edge_crosswalk,
      node_edges=node_edges,
      node_degree=degree,
  )


@dataclasses.dataclass
class Pedestrians:
  """Flat (M,) pedestrian slots.

  Attributes:
    active: (M,) bool.
    edge: (M,) int32 current edge; u: (M,) arc length from its start [m].
    direction: (M,) +1.0 or -1.0 along the edge.
    speed: (M,) walking speed [m/s] (0 for those standing).
    lateral: (M,) offset left of the edge [m].
    waiting: (M,) bool standing at a node before `next_edge`.
    next_edge: (M,) int32 edge to take from the node, -1 when walking.
    choices: (M,) int32 turns taken (keys the random choice).
    yaw: (M,) facing [rad].
    length, width, height: (M,) body extent [m].
  """

  active: np.ndarray
  edge: np.ndarray
  u: np.ndarray
  direction: np.ndarray
  speed: np.ndarray
  lateral: np.ndarray
  waiting: np.ndarray
  next_edge: np.ndarray
  choices: np.ndarray
  yaw: np.ndarray
  length: np.ndarray
  width: np.ndarray
  height: np.ndarray


def edge_pose(
    network: PedestrianNetwork,
    edge: np.ndarray,
    u: np.ndarray,
    lateral: np.ndarray,
):
  """xy (..., 2) and heading (...) at arc length u along edges (...)."""
  first = network.piece[:, 0].take(edge)
  second = u > first
  # Flat point indices (edge, k) of the piece's ends; take beats 2-D indexing.
  start_point = 3 * edge + second
  points = network.points.reshape(-1, 2)
  start = points.take(start_point, axis=0)
  end = points.take(start_point + 1, axis=0)
  piece = np.where(second, network.piece[:, 1].take(edge), first)
  along = np.where(second, u - first, u)
  frac = np.minimum(np.maximum(along / np.maximum(piece, 1e-6), 0.0), 1.0)
  delta = end - start
  # Flat piece indices (edge, k), as the points' above.
  piece_index = 2 * edge + second
  heading = network.piece_heading.reshape(-1).take(piece_index)
  normal = network.piece_normal.reshape(-1, 2).take(piece_index, axis=0)
  return start + delta * frac[..., None] + normal * lateral[..., None], heading


TABLED_TURNS = 16  # turns per pedestrian drawn ahead (`turn_draws`)


def turn_draws(scene_key: np.ndarray, slots: int) -> np.ndarray:
  """(S * P, TABLED_TURNS) the uniforms of each slot's first turns, drawn at once.

  Hashing the few walkers that reach a node at a step costs far more per value
  than one pass; the values are the ones `step_pedestrians` would draw.
  """
  m = np.arange(len(scene_key) * slots)
  return counter_random.uniform(
      scene_key[m // slots][:, None],
      (m % slots)[:, None],
      np.arange(TABLED_TURNS)[None],
      STREAM_TURN,
  )


def turn_uniforms(turns, scene_key, idx, slots, choices) -> np.ndarray:
  """(n,) turn uniforms of pedestrian slots idx (n,) at their `choices` turns,
  from the table `turns` (None: none) where it has them, else hashed."""
  tabled = choices < (0 if turns is None else turns.shape[1])
  u = np.empty(len(idx))
  if tabled.any():
    u[tabled] = turns.reshape(-1).take(
        idx[tabled] * turns.shape[1] + choices[tabled]
    )
  late = ~tabled
  if late.any():
    u[late] = counter_random.uniform(
        scene_key[idx[late] // slots],
        idx[late] % slots,
        choices[late],
        STREAM_TURN,
    )
  return u


def _pick_next_edge(network, u, node, came_from):
  """A random edge at `node` other than `came_from` (unless it is the only one),
  picked by uniforms u (n,)."""
  degree = network.node_degree[node]
  others = np.maximum(degree - 1, 1)
  pick = np.minimum((u * others).astype(np.int64), others - 1)
  edges = network.node_edges[node]  # (n, K)
  # Skip the edge we came along: take the pick-th entry among the others.
  is_back = edges == came_from[:, None]
  rank = np.cumsum(~is_back & (edges >= 0), axis=1) - 1
  chosen = np.where(
      (rank == pick[:, None]) & ~is_back & (edges >= 0), edges, -1
  )
  fallback = came_from  # a dead end: turn back
  best = chosen.max(axis=1)
  return np.where(best >= 0, best, fallback)


def step_pedestrians(
    peds: Pedestrians,
    network: PedestrianNetwork,
    scene_key: np.ndarray,
    slots: int,
    walk: np.ndarray,
    committed: np.ndarray,
    dt: float,
    turns: np.ndarray | None = None,
) -> None:
  """Advances pedestrians by dt in place.

  Args:
    peds: the pedestrians.
    network: their network.
    scene_key: (S,) random key per scene; slots: P.
    walk: (S, NC) bool walk signal; committed: (S, NC) bool a vehicle is
      committed to the crosswalk.
    dt: step [s].
    turns: `turn_draws(scene_key, slots)`, or None to hash every turn.
  """
  scene = np.arange(len(peds.u)) // slots
  moving = peds.active & ~peds.waiting & (peds.speed > 0)
  u = peds.u + peds.direction * peds.speed * dt
  length = network.length[peds.edge]
  arrived = moving & ((u >= length) | (u <= 0.0))
  peds.u[:] = np.where(moving, np.minimum(np.maximum(u, 0.0), length), peds.u)
  idx = np.flatnonzero(arrived)
  if len(idx):
    node = network.ends[peds.edge[idx], np.where(peds.direction[idx] > 0, 1, 0)]
    u = turn_uniforms(turns, scene_key, idx, slots, peds.choices[idx])
    peds.next_edge[idx] = _pick_next_edge(network, u, node, peds.edge[idx])
    peds.choices[idx] += 1
    peds.waiting[idx] = True

  waiting = np.flatnonzero(peds.active & peds.waiting)
  if len(waiting) == 0:
    return
  nxt = peds.next_edge[waiting]
  cw = network.crosswalk[nxt]
  sc = scene[waiting]
  c = np.maximum(cw, 0)
  may_go = (cw < 0) | (walk[sc, c] & ~committed[sc, c])
  go = waiting[may_go]
  nxt = nxt[may_go]
  here = network.ends[peds.edge[go], np.where(peds.direction[go] > 0, 1, 0)]
  starts_here = network.ends[nxt, 0] == here
  peds.edge[go] = nxt
  peds.direction[go] = np.where(starts_here, 1.0, -1.0)
  peds.u[go] = np.where(starts_here, 0.0, network.length[nxt])
  peds.waiting[go] = False
  peds.next_edge[go] = -1


def crossing_hull(
    peds: Pedestrians,
    network: PedestrianNetwork,
    num_scenes: int,
    num_crosswalks: int,
    slots: int,
):
  """Span of each crossing edge its pedestrians have still to walk over.

  Returns (low, high), each (S, NC) [m along the crossing edge]; low > high
  (an empty span) where nobody is on the crosswalk.
  """
  low = np.full((num_scenes, num_crosswalks), np.inf)
  high = np.full((num_scenes, num_crosswalks), -np.inf)
  cw = network.crosswalk[peds.edge]
  on = np.flatnonzero(peds.active & ~peds.waiting & (cw >= 0))
  if len(on) == 0:
    return low, high
  scene = on // slots
  u, forward = peds.u[on], peds.direction[on] > 0
  body = 0.6
  span_low = np.where(forward, u - body, 0.0)
  span_high = np.where(forward, network.length[peds.edge[on]], u + body)
  np.minimum.at(low, (scene, cw[on]), span_low)
  np.maximum.at(high, (scene, cw[on]), span_high)
  return low, high


def pedestrian_poses(peds: Pedestrians, network: PedestrianNetwork):
  """World xy (M, 2) and yaw (M,) of pedestrians (yaw kept while standing)."""
  xy, heading = edge_pose(network, peds.edge, peds.u, peds.lateral)
  walking = peds.active & ~peds.waiting & (peds.speed > 0)
  facing = np.where(peds.direction > 0, heading, heading + np.pi)
  peds.yaw[:] = np.where(walking, facing, peds.yaw)
  return xy, peds.yaw
