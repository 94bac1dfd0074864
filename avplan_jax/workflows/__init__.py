"""Whole jobs that write files: provision data, evaluate a checkpoint, run a
sweep or the study, write reports and figures (the layer under experiments/)."""
