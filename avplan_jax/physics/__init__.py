"""Physics shared by the synthetic world and the evaluation: the ground floor.

- `idm`: the Intelligent Driver Model's terms (car following).
- `separating_axes`: overlap of oriented boxes (the separating-axis theorem).

Every function takes the array library as `xp` (numpy or jax.numpy) and uses
only operations both provide, so the synthetic world runs it in numpy float64
and closed loop in jitted jnp float32. It imports nothing of the project
(tests/test_layers.py).
"""
