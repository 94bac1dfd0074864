"""The L5 dataset's fixed conventions, with no array library behind them.

The ego's size, the frame rate, the per-lane traffic-light states and the
order of the perception label probabilities. The data model (`structs`)
re-exports them; the synthetic generator and the road map read them from
here, so that a command that only writes data (`experiments.make_synthetic`)
starts without importing JAX (issue 32: the import was ~2 s of a ~16 s
generation of 2 h of driving).
"""

from __future__ import annotations

import enum

# The ego's extent is not stored in L5 data; this is the dataset's convention.
EGO_LENGTH_M = 4.87
EGO_WIDTH_M = 1.85
EGO_HEIGHT_M = 1.8

FRAME_RATE_HZ = 10.0
FRAMES_PER_HOUR = 36_000


class LaneLightState(enum.IntEnum):
  """State of the traffic light controlling a lane, per lane and frame."""

  NO_LIGHT = 0  # the lane has no traffic control
  UNKNOWN = 1  # controlled, but no face is reported active
  GREEN = 2
  YELLOW = 3
  RED = 4


# L5 label order of `label_probabilities` (17 entries).
L5_LABELS = (
    "NOT_SET",
    "UNKNOWN",
    "DONTCARE",
    "CAR",
    "VAN",
    "TRAM",
    "BUS",
    "TRUCK",
    "EMERGENCY_VEHICLE",
    "OTHER_VEHICLE",
    "BICYCLE",
    "MOTORCYCLE",
    "CYCLIST",
    "MOTORCYCLIST",
    "PEDESTRIAN",
    "ANIMAL",
    "AVRESEARCH_DONTCARE",
)
L5_LABEL_INDEX = {name: i for i, name in enumerate(L5_LABELS)}
# The usual agent filter sums CAR..ANIMAL (indices 3-15 inclusive).
L5_KEPT_LABELS = slice(L5_LABEL_INDEX["CAR"], L5_LABEL_INDEX["ANIMAL"] + 1)
