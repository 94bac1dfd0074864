"""The procedural city map: street grid, lanes, junction control, sidewalks,
crosswalks and buildings, put together from a seed by `city_builder`.

`city_map` is the map model (`MapParams`, `CityMap`); it becomes a
`data.road_map.RoadMap` for the rest of the project. It may import
`counter_random` and, outside the world, `data`, `physics` and `host_geometry`;
nothing of the other synthetic rooms (tests/test_layers.py).
"""
