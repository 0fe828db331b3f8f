"""Bellows thrust of the separation joint, per gas cell (DESIGN 2.5).

The two rails act as a piston and cylinder (paper, "PLF Separation Model", Fig. 2): the bellows
interior (subcell C of a cell) pushes the rails apart with

    F_i = (p_C,i - p_amb) * w * l_i        while the opening delta_i is within the stroke    (DESIGN 2.5)
    F_i = 0                                once the bellows has passed its stroke and vented

w: effective bellows width [m]; l_i: joint length of cell i [m]; pressures in Pa; F in N.
The force acts on each rail along that rail's separation direction (in the skin surface, normal to
the joint line), i.e. it pushes the rails apart circumferentially; ``joint.kinematics.side_forces``
applies it. A gauge pressure below ambient gives a negative (closing) force: that is the physics
of the piston, not clipped.

Energy: the gas does ``p_C w l d(delta)`` of work (the ``p dV`` term of the gas network, with
``V_C = V_C0 + w l delta``); the rails receive ``(p_C - p_amb) w l d(delta)``; the difference,
``p_amb w l d(delta)``, pushes the surrounding atmosphere (vacuum-chamber gas) away.

Arrays are flat over the cells of all joints (any shape works; all arguments broadcast). SI units.
"""

from __future__ import annotations

import numpy as np


def bellows_vented(opening, stroke, vented_before=None) -> np.ndarray:
    """Latched vent flags: True once a cell's opening [m] has exceeded ``stroke`` [m].

    Latched because the bellows is torn open / disengaged past its stroke: a gap that closes again
    does not re-seal it.
    """
    past = np.asarray(opening, dtype=float) > stroke
    if vented_before is None:
        return past
    return np.asarray(vented_before, dtype=bool) | past


def bellows_force(p_c, p_amb, width, cell_length, vented) -> np.ndarray:
    """Separating force per cell [N]: ``(p_C - p_amb) w l`` while not vented, else 0 (DESIGN 2.5).

    p_c [Pa] subcell-C pressures, p_amb [Pa], width w [m], cell_length l [m], vented (bool flags from
    ``bellows_vented``). Positive pushes the rails apart.
    """
    p_c = np.asarray(p_c, dtype=float)
    if not np.all(np.isfinite(p_c)):
        bad = int(np.flatnonzero(~np.isfinite(np.ravel(p_c)))[0])
        raise FloatingPointError(f"bellows_force: non-finite bellows pressure at cell {bad}")
    f = (p_c - p_amb) * width * np.asarray(cell_length, dtype=float)
    return np.where(vented, 0.0, f)


def bellows_displaced_volume(width, cell_length, opening) -> np.ndarray:
    """Volume swept by the rails in each cell [m^3]: ``w l delta`` (the V_C - V_C0 of DESIGN 2.3).

    Given here so that the gas network and the force use the very same piston area ``w l``.
    """
    return width * np.asarray(cell_length, dtype=float) * np.asarray(opening, dtype=float)


def bellows_power(force, opening_rate) -> np.ndarray:
    """Power delivered to the rails by the bellows [W]: ``F * d(delta)/dt`` per cell."""
    return np.asarray(force, dtype=float) * np.asarray(opening_rate, dtype=float)
