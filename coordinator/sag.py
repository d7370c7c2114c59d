"""The members' cables as they hang, as the coordinator believes them each cycle: pure.

A cable with weight (its module's ``[modules.cable] mass``) is an elastic catenary
(:mod:`schemas.catenary`). From each member's newest readings, its pulley-end tension ``T_B``
(the load cell), its pulley-end tangent ``t_B`` (the direction encoders, in the world) and its
unstretched length ``L0`` (the drum: the agent's length reading less the stretch it added,
``L0 = l / (1 + T_B / EA)``), :class:`Cables` holds

- the chord from its attachment to its exit point (the forward kinematics'
  ``hang(t_B, T_B, L0)``): what the pose estimate and the anchor watch fit the pose to;
- the attachment-end pull ``T_B t_B - W z`` (``W = w L0`` its weight): its unit vector is the
  structure matrix's column, its size the tension the payload feels;
- the QP's bounds at the attachment end: the module's ``[t_min, t_max]`` at its pulley mapped
  along that direction (:func:`schemas.catenary.attachment_tension`), the floor raised to the
  least tension that keeps its sag under the rig file's bounds
  (:func:`schemas.catenary.sag_floor`);
- and back: the setpoint is the pulley-end tension that gives the QP's attachment-end one.

A rig whose cables have no weight gets the readings as they are (the straight line).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas import catenary
from schemas.rig import Rig

LEAST_TENSION = 1.0  # N: a reading under it is taken as this (a cable's shape needs a pull)
SAG_MARGIN = 0.1
"""The sag floor's margin over the least tension that keeps a cable's sag in its bounds: the
small-sag form's error (under 5 %) and the tension loop's ripple about its setpoint (1-2 %
on span30-steel, E6; a loop that rings takes more: 25 % kept a 50 N rms ripple in bounds)."""


@dataclass(frozen=True, slots=True)
class Cables:
    """The members' cables this cycle (in the members' order; see the module's docstring).
    ``weights`` is each cable's whole weight ``W`` (N); zero for a straight cable, whose
    ``pulls`` are its ``units`` and whose bounds and setpoints pass unchanged."""

    lengths: np.ndarray  # chords' lengths, attachment to exit point (m)
    units: np.ndarray  # chords' unit vectors (n x 3, world)
    pulls: np.ndarray  # attachment-end unit vectors (n x 3): the structure matrix's columns
    tensions: np.ndarray  # the attachment-end tensions the readings mean (N)
    weights: np.ndarray  # each cable's weight W (N)
    floors: np.ndarray  # each cable's sag floor at its attachment end (N)

    @property
    def hangs(self) -> bool:
        """Whether any of them has weight."""
        return bool(np.any(self.weights > 0.0))

    def subset(self, keep: Sequence[int]) -> Cables:
        """These cables' of the members at positions ``keep``."""
        k = list(keep)
        return Cables(self.lengths[k], self.units[k], self.pulls[k], self.tensions[k],
                      self.weights[k], self.floors[k])

    def bounds(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The QP's bounds at the attachment end for the modules' bounds at their pulleys,
        the floor raised to each cable's sag floor (never over its ceiling)."""
        if not self.hangs:
            return lo, hi
        up = self.pulls[:, 2]
        top = catenary.attachment_tension(hi, up, self.weights)
        low = np.maximum(catenary.attachment_tension(lo, up, self.weights), self.floors)
        return np.minimum(low, top), top

    def at_pulleys(self, tensions: np.ndarray) -> np.ndarray:
        """The pulley-end tensions (the setpoints) that give these attachment-end ones."""
        if not self.hangs:
            return tensions
        return catenary.pulley_tension(tensions, self.pulls[:, 2], self.weights)


class Sag:
    """The rig's cables' makes, by rig order, and the sag bounds of its ``[safety]``."""

    def __init__(self, rig: Rig) -> None:
        self.index = {m: i for i, m in enumerate(rig.module_ids)}
        self.weight = np.array([m.cable.weight for m in rig.modules])
        self.ea = np.array([m.cable_ea for m in rig.modules])
        self.hangs = bool(np.any(self.weight > 0.0))
        self.sag, self.angle = rig.safety.sag, rig.safety.sag_angle

    def chords(self, idx: Sequence[int] | np.ndarray, units: np.ndarray, tensions: np.ndarray,
               lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The chords (n x 3, attachment to exit point) of the cables of the modules at rig
        places ``idx`` from their pulley-end directions (world), tensions and length
        readings, and their unstretched lengths."""
        ea = self.ea[idx]
        tensions = np.maximum(tensions, LEAST_TENSION)
        unstretched = lengths / (1.0 + tensions / ea)
        return catenary.hang(units, tensions, unstretched, self.weight[idx], ea), unstretched

    def cables(self, idx: np.ndarray, measured: np.ndarray, lengths: np.ndarray,
               units: np.ndarray) -> Cables:
        """The cables of the modules at rig places ``idx`` from their load cells'
        tensions, their length readings (with their length offsets) and their pulley-end
        directions in the world."""
        if not self.hangs:
            none = np.zeros(len(idx))
            return Cables(lengths, units, units, measured, none, none)
        w = self.weight[idx]
        pulled = np.maximum(measured, LEAST_TENSION)
        chords, unstretched = self.chords(idx, units, pulled, lengths)
        size = np.sqrt(np.einsum("ij,ij->i", chords, chords))
        pull = catenary.pull_at_attachment(units, pulled, unstretched, w)
        felt = np.sqrt(np.einsum("ij,ij->i", pull, pull))
        floors = (1.0 + SAG_MARGIN) * catenary.sag_floor(chords, w, self.sag, self.angle)
        return Cables(size, chords / size[:, None], pull / felt[:, None], felt,
                      w * unstretched, floors)
