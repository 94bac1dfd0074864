"""On-device input pipeline: pure, jittable functions from a `Sample` batch to
what the planner sees, in the order `train/inputs.py` runs them.

- `sensors`: cheaper perception (range, field of view, noise, masking) and the
  commodity-sensor error models, one profile per scene in a mixed fleet.
- `perturb`: the Ackermann perturbation of the ego and its kinematic rejoin fit.
- `raster`: the bird's-eye-view raster (parameters, boxes, map, exact fill).

The three import none of each other; each may import `data`, `physics` and
`geometry` below (tests/test_layers.py).
"""
