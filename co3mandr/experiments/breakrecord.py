"""One cable break's figures and what counts as lost (issue 34), for the campaign in the
harness (:mod:`co3mandr.experiments.breaks`) and its sample on the multi-process rig
(:mod:`co3mandr.experiments.breaks_live`)."""

from __future__ import annotations

from dataclasses import dataclass

WATCH = 3.0  # s watched after each break
RECOVERED = 0.01  # m from the reference: back on its path
STILL = 0.02  # m/s from the reference's velocity: moving with it, not swinging
DWELL = 0.25  # s the payload stays back on its path and still: recovered from its start
LOST = 0.10  # m from the reference: the payload is lost
GROUND = 0.005  # m above the floor: the payload touches the ground
CLEAR = 0.05  # m above the floor: a reference that high does not mean to touch it


@dataclass(frozen=True, slots=True)
class Break:
    """One break's figures (:mod:`co3mandr.experiments.breaks`); times in s after the cut,
    None where it never happened within the watch."""

    rig: str
    phase: str
    module: str
    t: float  # s of the rig's time at the cut
    out_before: int  # members at the phase's start that were out at the cut (none expected)
    can_carry: bool  # whether the cables left can hold the payload where it was
    detected_s: float | None
    isolated: bool
    safe: bool  # the coordinator went SAFE (every drum locked) within the watch
    recovered_s: float | None
    worst_mm: float
    rms_after_mm: float | None  # from the recovery to the end of the watch
    tension_peak_pct: float  # the remaining cables' highest tension, % of its t_max
    lost: bool
    why: str  # why it counts as lost ("" when not)


def lost_why(worst: float, grounded: bool, peak: float) -> str:
    """Why a break counts as lost ("" when it does not): its worst distance from the path
    (m), whether it touched the ground unplanned, the rest's peak tension (of ``t_max``)."""
    return ("off its path by more than 10 cm" if worst > LOST else
            "on the ground" if grounded else
            "a remaining cable past its t_max" if peak > 1.0 else "")
