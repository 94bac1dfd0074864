"""The Intelligent Driver Model (Treiber et al., 2000): car-following terms.

IDM's acceleration of a vehicle at speed v behind an obstacle at gap s moving
at v_lead is a (1 - (v / v0)^4 - (s* / s)^2), with the desired gap

    s* = s0 + max(0, v T + v (v - v_lead) / (2 sqrt(a b)))

(a: maximum acceleration, b: comfortable braking, s0: gap kept at standstill,
T: time headway, v0: desired speed). Its users compose the terms their way:
the synthetic world adds the free-road term (`free_road_term`) to the
strongest of several interaction terms (`interaction_term`); closed loop's
reactive agents replace the free-road term by their log and cap s* by the
logged gap (`acceleration_without_free_road`).

Shapes: any, broadcast together; `xp` is numpy or jax.numpy.
"""

from __future__ import annotations


def desired_gap(
    speed,
    lead_speed,
    *,
    min_gap,
    headway,
    max_accel,
    comfortable_brake,
    xp,
    gap_cap=None,
):
  """IDM's desired gap s* [m] (module docstring), clipped to [0, gap_cap].

  gap_cap: the largest desired gap [m] (None or inf: no cap); a cap <= 0 (boxes
  that overlap already) makes s* = 0.
  """
  desired = min_gap + xp.maximum(
      0.0,
      speed * headway
      + speed
      * (speed - lead_speed)
      / (2.0 * xp.sqrt(max_accel * comfortable_brake)),
  )
  if gap_cap is None:
    return desired
  return xp.clip(desired, 0.0, xp.maximum(gap_cap, 0.0))


def interaction_term(desired, distance, *, max_accel, min_distance, xp):
  """IDM's braking term -a (s* / s)^2 [m/s^2]; 0 where `distance` is inf.

  distance: s [m], floored at `min_distance` [m] before the division.
  """
  ratio = desired / xp.maximum(distance, min_distance)
  return xp.where(xp.isfinite(distance), -max_accel * ratio * ratio, 0.0)


def acceleration_without_free_road(
    desired, distance, *, max_accel, min_distance, xp
):
  """a (1 - (s* / s)^2) [m/s^2]: IDM with v0 = inf; a where `distance` is inf.

  distance: s [m], floored at `min_distance` [m] before the division.
  """
  ratio = desired / xp.maximum(distance, min_distance)
  return xp.where(
      xp.isfinite(distance), max_accel * (1.0 - ratio * ratio), max_accel
  )


def free_road_term(speed, target, *, max_accel, comfortable_brake, xp):
  """IDM's free-road term a (1 - (v / v0)^4) [m/s^2], never below -b.

  target: v0 [m/s], floored at 0.1 before the division.
  """
  ratio = speed / xp.maximum(target, 0.1)
  return xp.maximum(max_accel * (1.0 - ratio**4), -comfortable_brake)
