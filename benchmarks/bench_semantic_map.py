"""Semantic map throughput: parse, chunk and query a realistic-size L5 map.

Writes a synthetic `semantic_map.pb` the size of the real L5 map (about 8,000
lanes of ~20 vertices, 500 crosswalks, 300 lights with 3 faces each) with
`l5_semantic_map.write_semantic_map`, then times:

* parsing it into a world-frame RoadMap (first call in the process, then again),
  and loading the same RoadMap from a `road_map.json` (the cache alternative);
* `map_chunks.chunk_lanes` (chunks + cKDTree, once per dataset);
* `map_chunks.scene_map` around a 25 s ego path (once per scene record) and
  `map_chunks.chunks_near` for one pose.

Run: python -m benchmarks.bench_semantic_map [--grid 23] [--repeats 20]
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from absl import flags
import numpy as np

from avplan_jax.data import l5_semantic_map as sm
from avplan_jax.data import map_chunks
from avplan_jax.data import road_map as rm
from benchmarks import flag_args

BLOCK_M = 100.0  # intersection spacing
LANE_WIDTH_M = 3.5
VERTICES = 20
FRAME = sm.GeoFrame(lat_deg=37.429, lng_deg=-122.154, alt_m=10.0)


def _shared_dir() -> Path:
  beside_repo = Path(__file__).resolve().parents[2] / "shared"
  return beside_repo if beside_repo.exists() else Path("/work/shared")


def _lane_between(lane_id, start, end, offset, rng, **links):
  """A lane from start to end, its centre `offset` m right of the line, wiggling."""
  along = np.linspace(0.0, 1.0, VERTICES)[:, None]
  direction = (end - start) / np.linalg.norm(end - start)
  right = np.array([direction[1], -direction[0]])
  wiggle = 0.3 * np.sin(
      np.pi * along * rng.integers(1, 4)
  )  # not perfectly straight
  centre = start + along * (end - start) + (offset + wiggle) * right
  half = 0.5 * LANE_WIDTH_M * right
  return rm.Lane(lane_id, left=centre - half, right=centre + half, **links)


def grid_map(
    grid: int, num_lights: int = 300, num_crosswalks: int = 500, seed: int = 0
) -> rm.RoadMap:
  """Local-frame RoadMap of a grid of two-lane-each-way streets.

  Each street between two intersections holds 2 lanes per direction; each
  intersection holds a through lane per approaching lane. Lights control the
  through lanes of the first `num_lights` intersections.
  """
  rng = np.random.default_rng(seed)
  node = lambda i, j: np.array([i * BLOCK_M, j * BLOCK_M])  # noqa: E731
  lanes, lights, crosswalks = [], [], []
  inset = 10.0  # streets stop this far from an intersection's centre
  directions = [(1, 0), (-1, 0), (0, 1), (0, -1)]
  for i in range(grid):
    for j in range(grid):
      light_id = f"L{i}_{j}" if len(lights) < num_lights else None
      if light_id:
        lights.append(
            rm.TrafficLight(
                light_id,
                {
                    f"{light_id}r": "red",
                    f"{light_id}y": "yellow",
                    f"{light_id}g": "green",
                },
            )
        )
      for di, dj in directions:
        ni, nj = i + di, j + dj
        if not (0 <= ni < grid and 0 <= nj < grid):
          continue
        start, end = node(i, j), node(ni, nj)
        unit = (end - start) / BLOCK_M
        for k in range(2):  # two lanes each way, k = 0 next to the centre line
          offset = (k + 0.5) * LANE_WIDTH_M
          street = f"s{i}_{j}_{ni}_{nj}_{k}"
          through = (
              f"t{ni}_{nj}_{di}_{dj}_{k}"  # crossing the intersection ahead
          )
          lanes.append(
              _lane_between(
                  street,
                  start + inset * unit,
                  end - inset * unit,
                  offset,
                  rng,
                  successors=(through,),
                  left_neighbour=f"s{i}_{j}_{ni}_{nj}_{1 - k}"
                  if k == 1
                  else None,
                  right_neighbour=f"s{i}_{j}_{ni}_{nj}_{1 - k}"
                  if k == 0
                  else None,
              )
          )
          after = (
              f"s{ni}_{nj}_{ni + di}_{nj + dj}_{k}"
              if 0 <= ni + di < grid and 0 <= nj + dj < grid
              else None
          )
          ahead_light = f"L{ni}_{nj}"
          lanes.append(
              _lane_between(
                  through,
                  end - inset * unit,
                  end + inset * unit,
                  offset,
                  rng,
                  successors=(after,) if after else (),
                  light_ids=(ahead_light,)
                  if ni * grid + nj < num_lights
                  else (),
              )
          )
      if len(crosswalks) < num_crosswalks:
        corner = node(i, j) + np.array([inset, -inset])
        crosswalks.append(
            rm.Crosswalk(
                f"c{i}_{j}",
                corner
                + np.array(
                    [[0.0, 0.0], [4.0, 0.0], [4.0, 2 * inset], [0.0, 2 * inset]]
                ),
            )
        )
  return rm.RoadMap(lanes, crosswalks, lights)


def ego_path(road_map: rm.RoadMap, seconds: float = 25.0, speed: float = 10.0):
  """(F, 2) world ego positions at 10 Hz following successors from the first lane."""
  lanes = {lane.id: lane for lane in road_map.lanes}
  lane, points = road_map.lanes[0], []
  while lane is not None and len(points) < 200:
    points.append(0.5 * (lane.left + lane.right))
    lane = lanes.get(lane.successors[0]) if lane.successors else None
  centre = np.concatenate(points)
  arc = np.concatenate(
      [[0.0], np.cumsum(np.linalg.norm(np.diff(centre, axis=0), axis=1))]
  )
  targets = np.minimum(np.arange(0.0, seconds, 0.1) * speed, arc[-1])
  return np.stack([np.interp(targets, arc, centre[:, d]) for d in range(2)], -1)


def _best_of(fn, repeats):
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    result = fn()
    times.append(time.perf_counter() - start)
  return min(times), float(np.mean(times)), result


def define_flags() -> None:
  """The command's flags, as `main` reads them (`flag_args`)."""
  flags.DEFINE_integer("grid", 23, "intersections per side")
  flags.DEFINE_integer("repeats", 20, "timed calls (best and mean)")
  flags.DEFINE_string(
      "meta",
      str(_shared_dir() / "data" / "l5kit_sample" / "meta.json"),
      "the L5 meta.json (world frame of the map)",
  )


def main(args):
  local_map = grid_map(args.grid)
  with tempfile.TemporaryDirectory() as tmp:
    pb_path = os.path.join(tmp, "semantic_map.pb")
    start = time.perf_counter()
    sm.write_semantic_map(local_map, pb_path, FRAME)
    write_s = time.perf_counter() - start
    vertices = sum(len(l.left) + len(l.right) for l in local_map.lanes)
    print(
        f"map: {len(local_map.lanes)} lanes ({vertices} boundary vertices), "
        f"{len(local_map.crosswalks)} crosswalks, {len(local_map.lights)} lights; "
        f"{os.path.getsize(pb_path) / 1e6:.1f} MB written in {write_s:.2f} s"
    )

    start = time.perf_counter()
    road_map, stats = sm.read_semantic_map(
        pb_path, args.meta, return_stats=True
    )
    cold_s = time.perf_counter() - start
    warm_s, _, _ = _best_of(lambda: sm.read_semantic_map(pb_path, args.meta), 3)
    assert not stats.problems, stats.summary()
    print(f"parse: first {cold_s:.2f} s, again (best of 3) {warm_s:.2f} s")

    json_path = os.path.join(tmp, rm.ROAD_MAP_FILE)
    start = time.perf_counter()
    rm.save_road_map(road_map, json_path)
    save_s = time.perf_counter() - start
    load_s, _, _ = _best_of(lambda: rm.load_road_map(json_path), 3)
    print(
        f"road_map.json of the same map: save {save_s:.2f} s, load {load_s:.2f} s "
        "(slower than parsing the .pb: no cache)"
    )

  chunk_s, _, chunks = _best_of(
      lambda: map_chunks.chunk_lanes(road_map, points=16), 3
  )
  print(f"chunk_lanes (P=16): {chunk_s:.2f} s for {len(chunks.centre)} chunks")

  path = ego_path(road_map)
  origin = path[0]
  best, mean, (polylines, _, dropped) = _best_of(
      lambda: map_chunks.scene_map(
          road_map,
          chunks,
          path,
          origin,
          max_lanes=768,
          max_crosswalks=16,
          crosswalk_points=8,
      ),
      args.repeats,
  )
  kept = int(polylines.lane_exists.sum())
  print(
      f"scene_map (25 s path, L=768): best {best * 1e3:.1f} ms, mean "
      f"{mean * 1e3:.1f} ms; {kept} chunks kept, {dropped}"
  )
  best, mean, near = _best_of(
      lambda: map_chunks.chunks_near(chunks, path[:1], 60.0), args.repeats * 10
  )
  print(
      f"chunks_near (one pose, 60 m): best {best * 1e6:.0f} us, mean "
      f"{mean * 1e6:.0f} us; {len(near)} candidate chunks"
  )


if __name__ == "__main__":
  flag_args.run(define_flags, main)
