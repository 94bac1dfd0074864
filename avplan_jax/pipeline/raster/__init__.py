"""The bird's-eye-view raster of a sample: what the planner sees.

`rasterize` draws every channel; `raster_params` holds the static settings and
the ego-frame -> pixel mapping; `raster_boxes` and `raster_map` turn agents and
map elements into polygons; `raster_scanline`, `raster_pairs`,
`raster_centre_runs` and `raster_windows` fill them (exact area coverage or
pixel centres, on column windows).

It may import `data`, `physics` and `geometry`, and no other part of the
pipeline (tests/test_layers.py); `model` reads `raster_params` for its input
channels.
"""
