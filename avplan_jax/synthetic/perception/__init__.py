"""What the AV perceives of a simulated scene, as L5 zarr records.

`occlusion` decides what a roof-mounted lidar sees past buildings and vehicles;
`perception` turns the simulated states into AV-grade detections and tracks.

It may import `simulation`, `traffic`, `city`, `counter_random` and, outside
the world, `data`, `physics` and `host_geometry`; not `dataset`
(tests/test_layers.py).
"""
