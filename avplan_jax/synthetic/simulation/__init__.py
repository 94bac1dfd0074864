"""A batch of scenes run step by step: traffic, pedestrians and the expert ego.

`population` places the ego and who is around at the start, `expert` and
`lane_change` drive the ego, `simulator` steps everything together.

It may import `traffic`, `city`, `counter_random` and, outside the world,
`data`, `physics` and `host_geometry`; not `perception` or `dataset`
(tests/test_layers.py).
"""
