"""The swing/stance rule of one leg (no rclpy): the schedule corrected by the measured contact.

One leg is in one of three states: SWING, STANCE, or LATE (scheduled in stance but
not touching yet after a swing: the swing goes on, reaching down). Per tick:

- scheduled swing: SWING, unless the foot touched down after ``early_fraction`` of
  the swing; then STANCE until the scheduled swing ends (early touchdown, latched);
- scheduled stance and contact: STANCE;
- scheduled stance without contact after a swing or a late swing: LATE; a stance
  leg that loses contact briefly stays in STANCE (slip, bounce).

:func:`leg_step` is the transition; the NMPC's ContactFSM keeps each leg's state
between ticks, :func:`planned_swing_stance` applies it without memory to a planned
swing window (the whole-body controllers' stance decision).
"""

from __future__ import annotations

SWING, STANCE, LATE = "swing", "stance", "late"
EARLY_TOUCHDOWN_FRACTION = 0.6   # default: a touchdown after this fraction of the swing ends it
LATE_WINDOW = 0.2                # s past the planned touchdown a swing may stay late (no memory)


def swing_progress(t: float, t0: float, t1: float) -> float:
    """(t - t0) / (t1 - t0): the fraction of the swing [t0, t1] elapsed at t."""
    return (t - t0) / max(t1 - t0, 1e-9)


def leg_step(state: str, early: bool, scheduled_stance: bool, touching: bool, progress: float,
             early_fraction: float = EARLY_TOUCHDOWN_FRACTION) -> tuple[str, bool]:
    """(state, early) of one leg after one tick, from its previous (state, early).

    ``progress`` is the swing fraction elapsed (only read in a scheduled swing);
    ``early`` records an early touchdown in the current swing (cleared in stance).
    """
    if scheduled_stance:
        if touching:
            return STANCE, False
        if state in (SWING, LATE):
            return LATE, False
        return state, False
    if touching and progress >= early_fraction:
        early = True
    return (STANCE if early else SWING), early


def planned_swing_stance(t: float, t0: float, t1: float, touching: bool,
                         early_fraction: float = EARLY_TOUCHDOWN_FRACTION,
                         late_window: float = LATE_WINDOW) -> bool:
    """Whether a leg whose swing is planned over [t0, t1] is in stance at t (no memory).

    :func:`leg_step` for a leg taken as swinging since liftoff: during the window it
    is in stance only after an early touchdown, for ``late_window`` after t1 only
    with contact (late otherwise); before t0 and after that it is in stance.
    """
    if t0 <= t < t1:
        state, _ = leg_step(SWING, False, False, touching, swing_progress(t, t0, t1), early_fraction)
    elif t1 <= t < t1 + late_window:
        state, _ = leg_step(SWING, False, True, touching, 1.0, early_fraction)
    else:
        return True
    return state == STANCE
