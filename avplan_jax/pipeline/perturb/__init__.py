"""Ego perturbation for training: shift the current pose, rejoin the future.

`perturb` draws the shift and rebuilds the sample in the perturbed ego frame;
`ackermann` is the bounded kinematic (bicycle) model and the rejoin fit.

It may import `data`, `physics` and `geometry`, and no other part of the
pipeline (tests/test_layers.py).
"""
