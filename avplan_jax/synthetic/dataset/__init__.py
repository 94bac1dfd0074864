"""A generated dataset on disk: generation, writing, and its statistics.

`generate` runs the world scene by scene into the L5 layout (its entry point
`generate.generate_dataset`), `writer` appends zarr blocks resumably,
`statistics` describes a written dataset.

The top room of the world: it may import every other synthetic room and,
outside the world, `data`, `physics` and `host_geometry` (tests/test_layers.py).
"""
