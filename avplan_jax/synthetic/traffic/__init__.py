"""Road users and the rules they follow on a city map.

The lane graph as arrays (`network`), the kinds of road users (`agent_types`),
vehicles (`vehicles`, `arrivals`), car following (`idm`, `leaders`), rights of
way (`junction_control`, `signals`, `crosswalks`), pedestrians, one step of all
vehicle traffic (`traffic`), and the overlap check of road users (`boxes`).

It may import `city`, `counter_random` and, outside the world, `data`,
`physics` and `host_geometry`; not `simulation`, `perception` or `dataset`
(tests/test_layers.py).
"""
