"""Training: state, loss, optimizer, jitted steps, sharding, checkpoints, loop."""
