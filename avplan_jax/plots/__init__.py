"""Every figure of the project, one room (matplotlib, no pyplot state).

Drawing from plain arrays and the data model's records: metrics
(`eval_plots`), influence, rollouts, dataset distributions, scene animations
(`animation`). Figures that read their inputs first: a sweep's result rows
(`sweep_figures`, the sensor-budget front `budget_front`), rasters as the
planner sees them (`raster_image`, which runs the pipeline), an evaluation's
pictures (`eval_pictures`), a scene from disk (`scene_animation`).

It sits below workflows (whose jobs call it) and above sweeps: it may import
sweeps and every layer under it, and synthetic (a scene's buildings); nothing
below it imports a figure (tests/test_layers.py).
"""
