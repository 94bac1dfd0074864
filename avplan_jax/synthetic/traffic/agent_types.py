"""The kinds of road users in the synthetic world, their L5 labels and sizes.

Sizes are ranges of (length, width, height) [m] typical of a US city centre:
compact to full-size cars, delivery vans, box trucks, city buses, cyclists with
their bikes, pedestrians.
"""

from __future__ import annotations

import numpy as np

from avplan_jax.data import conventions

EGO, CAR, VAN, TRUCK, BUS, CYCLIST, PEDESTRIAN, PARKED_CAR, CLUTTER = range(9)
NUM_KINDS = 9
VEHICLE_KINDS = (CAR, VAN, TRUCK, BUS, CYCLIST)  # drive in lanes

_L = conventions.L5_LABEL_INDEX
LABEL = np.array(
    [
        _L["CAR"],
        _L["CAR"],
        _L["VAN"],
        _L["TRUCK"],
        _L["BUS"],
        _L["CYCLIST"],
        _L["PEDESTRIAN"],
        _L["CAR"],
        _L["UNKNOWN"],
    ],
    np.int32,
)
# The class a tracker most often confuses each kind with (for split beliefs).
CONFUSED_LABEL = np.array(
    [
        _L["VAN"],
        _L["VAN"],
        _L["CAR"],
        _L["BUS"],
        _L["TRUCK"],
        _L["BICYCLE"],
        _L["CYCLIST"],
        _L["VAN"],
        _L["DONTCARE"],
    ],
    np.int32,
)

# (kind): ((length lo, hi), (width lo, hi), (height lo, hi)) [m]
_SIZE = {
    EGO: (
        (conventions.EGO_LENGTH_M,) * 2,
        (conventions.EGO_WIDTH_M,) * 2,
        (conventions.EGO_HEIGHT_M,) * 2,
    ),
    CAR: ((3.9, 5.1), (1.72, 1.95), (1.40, 1.75)),
    VAN: ((5.0, 6.2), (1.95, 2.10), (1.95, 2.60)),
    TRUCK: ((6.8, 10.0), (2.30, 2.50), (2.90, 3.80)),
    BUS: ((11.0, 12.5), (2.50, 2.55), (3.00, 3.30)),
    CYCLIST: ((1.65, 1.90), (0.55, 0.75), (1.60, 1.85)),
    PEDESTRIAN: ((0.45, 0.80), (0.45, 0.70), (1.50, 1.90)),
    PARKED_CAR: ((3.9, 5.4), (1.72, 2.00), (1.40, 2.00)),
    CLUTTER: ((0.3, 1.2), (0.3, 0.6), (0.5, 1.5)),
}
SIZE_LOW = np.array([[r[0] for r in _SIZE[k]] for k in range(NUM_KINDS)])
SIZE_HIGH = np.array([[r[1] for r in _SIZE[k]] for k in range(NUM_KINDS)])

# Traffic mix of moving vehicles (CAR, VAN, TRUCK, BUS, CYCLIST).
VEHICLE_MIX = np.array([0.85, 0.06, 0.03, 0.02, 0.04])


def draw_sizes(rng: np.random.Generator, kinds: np.ndarray) -> np.ndarray:
  """(n,) kinds -> (n, 3) (length, width, height) [m], uniform in each range."""
  low, high = SIZE_LOW[kinds], SIZE_HIGH[kinds]
  return low + (high - low) * rng.random((len(kinds), 3))
