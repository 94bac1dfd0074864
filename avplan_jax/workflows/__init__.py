"""Whole jobs that write files: provision data, evaluate a checkpoint, run a
sweep or the study, write reports (the layer under experiments/; the figures
they draw are in plots/)."""
