"""What a cheaper sensor would have seen of a sample: agents dropped or changed.

`degrade` (range, field of view, position and yaw noise) and `masking` (removing
agents, keeping the padding contract) are the simple model; the commodity
models (`sensor_models`, its error terms in the `sensor_*` modules, parameters
in `sensor_params`) add misses, ghosts, noise and tracker faults; `fleet_mix`
gives each scene of a batch one sensor profile.

It may import `data`, `physics` and `geometry`, and no other part of the
pipeline (tests/test_layers.py).
"""
