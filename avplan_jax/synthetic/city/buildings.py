"""Buildings of a city map: one per block, for what the AV can see.

Each block between four streets is filled by one building whose walls
stand `BUILDING_SETBACK_M` behind the sidewalks (a street removed from the grid
leaves two blocks whose buildings meet at its centre line). They carry no
semantics for the planner; perception uses them to decide what the AV can see.
"""

from __future__ import annotations

import numpy as np

from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic.city import ped_network
from avplan_jax.synthetic.city import street_grid


def building_footprints(nodes, segments, params: cm.MapParams) -> np.ndarray:
  """(NB, 4, 2) counter-clockwise footprints of the block buildings [m].

  A block is a grid cell; each of its sides is a street (the wall stands beyond
  that side's kerb, sidewalk and setback) or a removed segment (the wall is on
  its centre line). The corners are where consecutive walls meet.
  """
  by_ends = {(seg.node_a, seg.node_b): seg for seg in segments}
  node = lambda i, j: i * params.rows + j
  footprints = []
  for i in range(params.columns - 1):
    for j in range(params.rows - 1):
      ring = (node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1))
      walls = []
      for k in range(4):
        p, q = ring[k], ring[(k + 1) % 4]
        # The block lies left of p -> q (counter-clockwise ring): the kerb
        # right of q -> p.
        if (p, q) in by_ends:
          inset = (
              by_ends[(p, q)].kerb(False)
              + cm.SIDEWALK_M
              + cm.BUILDING_SETBACK_M
          )
        elif (q, p) in by_ends:
          inset = (
              by_ends[(q, p)].kerb(True) + cm.SIDEWALK_M + cm.BUILDING_SETBACK_M
          )
        else:
          inset = 0.0
        direction = street_grid.unit(nodes[q] - nodes[p])
        walls.append(
            (nodes[p] + street_grid.left_normal(direction) * inset, direction)
        )
      footprints.append(
          [
              ped_network.line_intersection(*walls[k - 1], *walls[k])
              for k in range(4)
          ]
      )
  return np.array(footprints, np.float64).reshape(-1, 4, 2)
