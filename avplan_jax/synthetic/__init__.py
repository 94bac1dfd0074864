"""The synthetic urban driving world: the embedded default data source.

Its rooms, bottom up; each may import the rooms listed before it, never one
after (tests/test_layers.py):

- `counter_random` (this folder): counter-based random numbers, every room's.
- `city`: the procedural city map, built from a seed.
- `traffic`: road users and their rules: vehicles, IDM, leaders, junctions,
  lights, crosswalks, pedestrians, and the step of vehicle traffic.
- `simulation`: a batch of scenes run step by step: who starts where, the
  expert ego (and its lane changes), the simulator.
- `perception`: what the AV's lidar sees of it (occlusion), as L5 records.
- `dataset`: the generated dataset: `generate.generate_dataset`, the zarr
  writer, the statistics of a written dataset.

Outside the world it may import `data`, `physics` and `host_geometry`.
"""
