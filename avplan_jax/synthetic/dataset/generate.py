"""Generates a synthetic dataset in the L5 layout: hours of expert driving.

Output of `generate_dataset(out_dir, hours, seed)`:

  out_dir/scenes.zarr         L5 zarr (scenes, frames, agents, traffic_light_faces)
  out_dir/road_map.json       the city (`road_map.RoadMap`)
  out_dir/synthetic.json      seed, hours, scenes, frames per scene, version
  out_dir/expert_events.json  per scene: what the expert did (`expert.scene_events`)

Determinism and resumption: a scene depends only on (seed, scene index); the map
on the map seed derived from the dataset seed (so datasets with different seeds,
e.g. train and validation, also drive in different cities). Scenes are simulated
in blocks; after each block is appended, `out_dir.partial/progress.json` records
the rows written (and `events.jsonl` there the block's expert events). An
interrupted run resumes after its last complete block, and the finished folder
is moved into place in one rename, so `out_dir` is never half-written.

Blocks are simulated by several processes at once: `generate_dataset`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import queue
import shutil
import sys
import traceback

import numpy as np
import tqdm

from avplan_jax.data import road_map as rm
from avplan_jax.synthetic.city import city_builder
from avplan_jax.synthetic.city import city_map as cm
from avplan_jax.synthetic import counter_random
from avplan_jax.synthetic.simulation import expert
from avplan_jax.synthetic.perception import perception
from avplan_jax.synthetic.simulation import population
from avplan_jax.synthetic.simulation import simulator
from avplan_jax.synthetic.dataset import writer

# 2: occlusion, range fade-out, coasting; 3: city-like signals, routes, traffic;
# 4: the expert changes lanes; 5: track ids churn as in the real L5 scene
# (`perception.IdChurn`; the second edition's world).
GENERATOR_VERSION = "5"
SCENES_PER_HOUR = 144
FRAMES_PER_SCENE = 248
# Scenes simulated together by default: more share each numpy call of a step
# (32 run ~7 % faster than 16 on the 2-core machine) at ~0.4 GB per process.
BLOCK_SCENES = 32
ZARR_NAME = "scenes.zarr"
INFO_FILE = "synthetic.json"
EVENTS_FILE = "expert_events.json"
_PROGRESS_FILE = "progress.json"
_EVENTS_PARTIAL = "events.jsonl"  # while generating: one line per scene done


def scenes_for_hours(hours: float) -> int:
  """Number of scenes making `hours` of driving (ceil(hours * 144)).

  Quantity: 1 h = 36,000 frames = 144 L5-sized scenes of 250 frames; scenes here
  have 248 frames (as in L5), and `hours` gives ceil(hours * 144) scenes.
  """
  if not hours > 0 or not math.isfinite(hours):
    raise ValueError(f"hours must be a positive number, got {hours!r}")
  return int(math.ceil(hours * SCENES_PER_HOUR - 1e-9))


def map_seed(seed: int) -> int:
  """The city seed of a dataset seed (different seeds, different cities)."""
  return int(
      counter_random.hash_keys(seed, 0x636974).astype(np.int64) & 0x7FFFFFFF
  )


def _params(hours, seed, frames_per_scene, warmup_frames, map_params, churn):
  return {
      "generator_version": GENERATOR_VERSION,
      "seed": int(seed),
      "hours": float(hours),
      "num_scenes": scenes_for_hours(hours),
      "frames_per_scene": int(frames_per_scene),
      "warmup_frames": int(warmup_frames),
      "map_seed": map_seed(seed),
      # As written to and read back from JSON (ranges become lists), so
      # that a stored run's settings compare equal to the same settings.
      "map_params": json.loads(json.dumps(vars(map_params))),
      "id_churn": dataclasses.asdict(churn),
  }


def _write_json(path: str, payload) -> None:
  tmp = path + ".tmp"
  with open(tmp, "w") as f:
    json.dump(payload, f, indent=1)
  os.replace(tmp, path)


def scene_blocks(
    first: int, end: int, block_scenes: int, workers: int
) -> list[np.ndarray]:
  """Scenes first .. end - 1 in blocks of at most `block_scenes` scenes.

  The blocks are as equal as possible and as many as a multiple of `workers`,
  so that the processes finish at about the same time (a last block simulated
  alone would leave the others idle). Nothing generated depends on the blocks.
  """
  num_scenes = end - first
  if num_scenes <= 0:
    return []
  count = -(-num_scenes // block_scenes)
  count = min(num_scenes, -(-count // workers) * workers)
  bounds = first + (np.arange(count + 1) * num_scenes) // count
  return [np.arange(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


def _resume_events(path: str, scenes_done: int) -> list:
  """Expert events of the first `scenes_done` scenes of an interrupted run.

  The file may hold events of a block whose progress was not recorded (the run
  stopped in between); they are cut off, so that the block's redo appends them
  once.
  """
  if scenes_done == 0:
    return []
  with open(path) as f:
    lines = f.read().splitlines()[:scenes_done]
  if len(lines) < scenes_done:
    raise ValueError(
        f"{path}: events of {len(lines)} scenes, but progress "
        f"says {scenes_done} scenes are done"
    )
  with open(path, "w") as f:
    f.write("".join(line + "\n" for line in lines))
  return [json.loads(line) for line in lines]


def simulate_block(
    world: simulator.World,
    seed: int,
    scene_indices,
    frames_per_scene: int,
    warmup_frames: int,
    churn: perception.IdChurn = perception.DEFAULT_CHURN,
):
  """(records, events) of dataset scenes `scene_indices` (one batch)."""
  setups = [
      population.draw_scene(
          world.city,
          world.network,
          world.ped_network,
          world.starts,
          seed,
          int(i),
      )
      for i in scene_indices
  ]
  log = simulator.simulate(
      world,
      setups,
      frames_per_scene,
      warmup_frames,
      log_radius_m=perception.LOG_RADIUS_M,
  )
  keys = np.array([s.scene_key for s in setups], np.int64)
  records = perception.perceive(
      world.city, log, scene_indices, keys, seed, churn
  )
  events = [
      expert.scene_events(
          log.ego_reason[s],
          log.ego_speed[s],
          log.ego_accel[s],
          log.ego_lane[s],
          world.network,
      )
      for s in range(len(setups))
  ]
  return records, events


# Blocks the calling process holds finished while it waits for an earlier one
# (from a helper that is slower than it).
_MAX_AHEAD = 4
_POLL_S = 2.0  # how often a waiting caller checks that its helpers still live


def _claim(claims, count: int) -> int | None:
  """The next block nobody has taken (counter `claims`), None when all are."""
  with claims.get_lock():
    number = claims.value
    if number >= count:
      return None
    claims.value = number + 1
  return number


def _jax_may_run_threads() -> bool:
  """Whether JAX has started its runtime (and threads) in this process."""
  if "jax" not in sys.modules:
    return False
  try:
    from jax._src import xla_bridge  # pylint: disable=g-import-not-at-top

    return xla_bridge.backends_are_initialized()
  except (ImportError, AttributeError):  # moved in another JAX: be careful
    return True


def worker_context():
  """How helper processes start: forked while JAX runs no threads here (fast:
  they share the caller's imports and world), else spawned (a fork of a
  process running JAX threads may deadlock)."""
  safe = (
      not _jax_may_run_threads()
      and "fork" in multiprocessing.get_all_start_methods()
  )
  return multiprocessing.get_context("fork" if safe else "spawn")


_HANDOVER = "handover"  # file names of the records helpers leave the caller


def _handover_path(folder: str, number: int, field: str) -> str:
  return os.path.join(folder, f"{_HANDOVER}.{number}.{field}.npy")


def _leave_records(
    records: perception.Records, folder: str, number: int
) -> None:
  """Writes a helper's records of block `number` for the caller to pick up.

  Files (in the page cache, removed as soon as read) cost a third of what
  pickling tens of megabytes through a pipe does.
  """
  for field in dataclasses.fields(perception.Records):
    np.save(
        _handover_path(folder, number, field.name), getattr(records, field.name)
    )


def _pick_up_records(folder: str, number: int) -> perception.Records:
  """The records a helper left for block `number`, memory-mapped; the files
  are removed at once (their mappings stay readable)."""
  arrays = {}
  for field in dataclasses.fields(perception.Records):
    path = _handover_path(folder, number, field.name)
    arrays[field.name] = np.load(path, mmap_mode="r")
    os.remove(path)
  return perception.Records(**arrays)


def _remove_handovers(folder: str) -> None:
  """Removes records left by the helpers of an interrupted run."""
  for name in os.listdir(folder):
    if name.startswith(_HANDOVER + "."):
      os.remove(os.path.join(folder, name))


def _worker_loop(
    world,
    seed,
    map_params,
    blocks,
    frames_per_scene,
    warmup_frames,
    churn,
    claims,
    results,
    handover,
) -> None:
  """A helper process: simulates the blocks it claims until none is left,
  leaving their records in folder `handover` and putting (block number,
  events) on `results`.

  world: the caller's, when forked; None when spawned (it builds its own).
  """
  try:
    if world is None:
      world = simulator.World.build(
          city_builder.generate_city_map(map_seed(seed), map_params)
      )
    while (number := _claim(claims, len(blocks))) is not None:
      records, events = simulate_block(
          world, seed, blocks[number], frames_per_scene, warmup_frames, churn
      )
      _leave_records(records, handover, number)
      results.put((number, events))
  except Exception:  # the caller raises it (a traceback text pickles safely)
    results.put((None, traceback.format_exc()))


def _receive(
    results, finished: dict, helpers, handover: str, wait: bool
) -> None:
  """Moves the results of helper processes into `finished` (block number ->
  (records, events)); waits for one if `wait`."""
  while True:
    try:
      number, result = (
          results.get(timeout=_POLL_S) if wait else (results.get_nowait())
      )
    except queue.Empty:
      if not wait:
        return
      if not any(h.is_alive() for h in helpers) and results.empty():
        codes = [h.exitcode for h in helpers]
        raise RuntimeError(
            f"synthetic data workers stopped (exit codes "
            f"{codes}) before sending their blocks"
        ) from None
      continue
    if number is None:
      raise RuntimeError(f"a synthetic data worker failed:\n{result}")
    finished[number] = (_pick_up_records(handover, number), result)
    wait = False  # got one; take the others only if already there


def _blocks_in_order(
    city,
    seed,
    blocks,
    frames_per_scene,
    warmup_frames,
    workers,
    map_params,
    churn,
    handover,
):
  """Yields (block, records, events) in block order, computed by `workers`
  processes: this one and `workers - 1` helpers, which hand their records
  over through files in folder `handover`.

  Every process takes the next block nobody has taken whenever it is free, so
  none waits while blocks remain (what the caller finishes ahead of the block
  due next, it holds until then).
  """
  if not blocks:
    return
  world = simulator.World.build(city)

  def simulate_here(block):
    return simulate_block(
        world, seed, block, frames_per_scene, warmup_frames, churn
    )

  if workers <= 1 or len(blocks) <= 1:
    for block in blocks:
      yield (block,) + simulate_here(block)
    return
  context = worker_context()
  forked = context.get_start_method() == "fork"
  claims, results = context.Value("q", 0), context.Queue()
  helpers = [
      context.Process(
          target=_worker_loop,
          daemon=True,
          args=(
              world if forked else None,
              seed,
              map_params,
              blocks,
              frames_per_scene,
              warmup_frames,
              churn,
              claims,
              results,
              handover,
          ),
      )
      for _ in range(workers - 1)
  ]
  for helper in helpers:
    helper.start()
  try:
    finished = {}  # block number -> (records, events)
    for number, block in enumerate(blocks):
      while number not in finished:
        _receive(results, finished, helpers, handover, wait=False)
        if number in finished:
          break
        mine = (
            _claim(claims, len(blocks)) if len(finished) < _MAX_AHEAD else None
        )
        if mine is not None:
          finished[mine] = simulate_here(blocks[mine])
        else:  # the block due next is with a helper
          _receive(results, finished, helpers, handover, wait=True)
      yield (block,) + finished.pop(number)
    for helper in helpers:
      helper.join()
  finally:
    for helper in helpers:
      if helper.is_alive():
        helper.terminate()
        helper.join()


def settings_mismatch(info_path: str, found: dict, asked: dict) -> str:
  """The one-line refusal of a cached dataset made with other settings: the
  differing keys only, and what to do (a cached world is never overwritten)."""
  keys = sorted(set(found) | set(asked))
  differing = [
      f"{key} {found.get(key, '(absent)')!r} here, {asked.get(key, '(absent)')!r}"
      " asked"
      for key in keys
      if found.get(key) != asked.get(key)
  ]
  folder = os.path.dirname(info_path)
  why = ""
  if found.get("generator_version") != asked.get("generator_version"):
    why = (
        f" (made by synthetic generator version {found.get('generator_version')};"
        f" this code writes version {asked.get('generator_version')})"
    )
  return (
      f"{info_path}: this cached synthetic dataset was made with other "
      f"settings{why}: {'; '.join(differing)}. Remove {folder} to have it made "
      "again, or set data.root to another folder"
  )


def generate_dataset(
    out_dir: str,
    hours: float,
    seed: int = 0,
    *,
    frames_per_scene: int = FRAMES_PER_SCENE,
    warmup_frames: int = 50,
    block_scenes: int = BLOCK_SCENES,
    map_params: cm.MapParams = cm.MapParams(),
    churn: perception.IdChurn = perception.DEFAULT_CHURN,
    workers: int | None = None,
    progress: bool = True,
) -> str:
  """Generates (or resumes, or finds complete) a dataset; returns `out_dir`.

  Speed: blocks are simulated by `workers` processes at once (this one and
  forked or spawned helpers, which hand their records over through files); each
  takes the next free block, and the blocks are evened out so that all finish
  together.

  Args:
    out_dir: the dataset folder (see the module docstring).
    hours: hours of driving; seed: dataset seed.
    frames_per_scene, warmup_frames: scene length and simulated lead-in.
    block_scenes: the most scenes simulated together (blocks are the unit of
      resumption; `scene_blocks` evens them out).
    map_params: size of the city.
    churn: how often track ids change (recorded in INFO_FILE).
    workers: processes simulating blocks in parallel, this one included
      (default: up to 2 CPUs); the output does not depend on it.
    progress: show a tqdm bar.

  Raises ValueError if `out_dir` holds a dataset made with other settings.
  """
  if workers is None:
    workers = min(2, os.cpu_count() or 1)
  params = _params(
      hours, seed, frames_per_scene, warmup_frames, map_params, churn
  )
  info_path = os.path.join(out_dir, INFO_FILE)
  if os.path.exists(out_dir):
    if not os.path.exists(info_path):
      raise ValueError(
          f"{out_dir}: exists and is not a synthetic dataset "
          f"(no {INFO_FILE})"
      )
    with open(info_path) as f:
      found = json.load(f)
    if found != params:
      raise ValueError(settings_mismatch(info_path, found, params))
    return out_dir

  staging = out_dir.rstrip("/") + ".partial"
  progress_path = os.path.join(staging, _PROGRESS_FILE)
  events_path = os.path.join(staging, _EVENTS_PARTIAL)
  state = {
      "params": params,
      "blocks_done": 0,
      "scenes_done": 0,
      "lengths": None,
  }
  if os.path.exists(progress_path):
    with open(progress_path) as f:
      previous = json.load(f)
    if previous["params"] == params and "scenes_done" in previous:
      state = previous
  if state["blocks_done"] == 0:
    shutil.rmtree(staging, ignore_errors=True)
  os.makedirs(staging, exist_ok=True)
  _remove_handovers(staging)
  events = _resume_events(events_path, state["scenes_done"])

  city = city_builder.generate_city_map(params["map_seed"], map_params)
  zarr_writer = writer.L5ZarrWriter(os.path.join(staging, ZARR_NAME))
  if state["lengths"] is not None:
    zarr_writer.truncate(state["lengths"])

  num_scenes = params["num_scenes"]
  todo = scene_blocks(state["scenes_done"], num_scenes, block_scenes, workers)
  bar = tqdm.tqdm(
      total=num_scenes,
      initial=state["scenes_done"],
      unit="scene",
      desc=f"synthetic {hours:g} h",
      disable=not progress,
  )
  with open(events_path, "a") as events_file:
    for block, records, block_events in _blocks_in_order(
        city,
        seed,
        todo,
        frames_per_scene,
        warmup_frames,
        workers,
        map_params,
        churn,
        staging,
    ):
      zarr_writer.append(records)
      # Events go to an append-only file: rewriting them all after every block
      # would cost time quadratic in the dataset size.
      events_file.write("".join(json.dumps(e) + "\n" for e in block_events))
      events_file.flush()
      events.extend(block_events)
      state["blocks_done"] += 1
      state["scenes_done"] += len(block)
      state["lengths"] = zarr_writer.lengths()
      _write_json(progress_path, state)
      bar.update(len(block))
  bar.close()

  rm.save_road_map(city.road_map, os.path.join(staging, rm.ROAD_MAP_FILE))
  _write_json(os.path.join(staging, EVENTS_FILE), events)
  _write_json(os.path.join(staging, INFO_FILE), params)
  os.remove(progress_path)
  os.remove(events_path)
  os.replace(staging, out_dir)
  return out_dir
