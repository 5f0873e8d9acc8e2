"""Solenoid logic of the directional valve V1 with hysteresis (section 2.5).

Solenoid y is energised for a positive load pressure ``p_L = p_a - alpha_ab
p_b`` (quadrants 1 and 4: side b open to the charge circuit), solenoid z for a
negative one (quadrants 2 and 3: side a open).  With hysteresis ``Omega`` the
valve only switches once ``p_L`` has passed ``+Omega`` or ``-Omega``; between
the two it keeps its latched state (Fig. 2.11).  ``Omega = 0`` switches on the
sign of ``p_L`` (and keeps the state at exactly ``p_L = 0``).  The two
solenoids are never energised together.

The logic has two states only (section 2.2: "the directional valve has two
states"), so the first update from the de-energised start (both solenoids
off: the safe state of a disarmed actuator, a fresh controller) always
energises one: by the sign of ``p_L`` beyond ``+-Omega``, and inside the band
the side at the lower chamber pressure (y if ``p_b < p_a``, else z).  The
hysteresis delays *switching* between the two states, not the first choice.
Why energise at once: with both paths closed the single-rod cylinder's area
difference ``(A_a - A_b) v`` has nowhere to go on a retraction, both chambers
are compressed together (``p_L`` stays near the small load force, inside
``+-Omega``, so the latch never switches) and the rod side climbs to the
relief pressure.  Why the lower side inside the band: there the sign of
``p_L`` is sensor noise, while the make-up check valves hold both chambers
at or above the charge pressure, so the lower one is the nearest to it and
opening it to the charge line moves the least oil (at rest at home, 0 kg,
``p_a`` is the charge pressure and ``p_b = p_a / alpha_ab``: opening side b
instead let the rod creep 4 mm before the first pulse).  Measured in
docs/control.md (section 7).

The latch is passed in and out (no hidden state) so the same function serves
the services, the compiled closed loop and the tests.

References
----------
.. [1] Thesis, section 2.2 (Fig. 2.5, eq 5) and section 2.5 (Fig. 2.11,
   Table 2.3: Omega = 0.2 MPa).
"""

from __future__ import annotations

from numba import njit

DEFAULT_OMEGA = 0.2e6
"""Default hysteresis half-width, Pa (section 2.5: 0.2 MPa)."""


@njit(cache=True, error_model="numpy")
def valve_update(p_l, sol_y, sol_z, omega, dp_ab):
    """Next solenoid state from the load pressure and the latched state.

    Parameters
    ----------
    p_l : float
        Load pressure ``p_a - alpha_ab p_b``, Pa.
    sol_y, sol_z : bool
        Latched solenoid states.
    omega : float
        Hysteresis half-width (>= 0), Pa.
    dp_ab : float
        ``p_a - p_b``, Pa: picks the side to open from the de-energised
        state inside the band (y if positive, else z).

    Returns
    -------
    (bool, bool)
        New ``(sol_y, sol_z)``: exactly one of them True.
    """
    if p_l > omega:
        return True, False
    if p_l < -omega:
        return False, True
    if sol_y and sol_z:
        # An invalid latch (both on) is resolved by the sign of p_L.
        return p_l >= 0.0, p_l < 0.0
    if not (sol_y or sol_z):
        # Nothing latched yet: open the chamber at the lower pressure.
        return dp_ab > 0.0, dp_ab <= 0.0
    return sol_y, sol_z


def load_pressure(p_a: float, p_b: float, alpha_ab: float = 0.75) -> float:
    """``p_L = p_a - alpha_ab p_b`` (eq 5), Pa."""
    return p_a - alpha_ab * p_b


class SolenoidLogic:
    """Stateful convenience wrapper of :func:`valve_update`.

    Examples
    --------
    >>> v = SolenoidLogic(omega=0.2e6)
    >>> v.update(-0.1e6), v.update(0.1e6), v.update(0.3e6), v.update(-0.1e6), v.update(-0.3e6)
    ((False, True), (False, True), (True, False), (True, False), (False, True))
    """

    def __init__(self, omega: float = DEFAULT_OMEGA, alpha_ab: float = 0.75,
                 sol_y: bool = False, sol_z: bool = False):
        if omega < 0.0:
            raise ValueError("omega must be >= 0")
        if sol_y and sol_z:
            raise ValueError("solenoids y and z must not both be energised")
        self.omega = float(omega)
        self.alpha_ab = float(alpha_ab)
        self.state = (bool(sol_y), bool(sol_z))

    def update(self, p_l: float, dp_ab: float | None = None) -> tuple[bool, bool]:
        """Feed the load pressure (Pa) and return ``(sol_y, sol_z)``.

        ``dp_ab = p_a - p_b`` picks the first side inside the band; without
        it the sign of ``p_l`` does.
        """
        dp = float(p_l) if dp_ab is None else float(dp_ab)
        y, z = valve_update(float(p_l), self.state[0], self.state[1], self.omega, dp)
        self.state = (bool(y), bool(z))
        return self.state

    def update_pressures(self, p_a: float, p_b: float) -> tuple[bool, bool]:
        """Feed the chamber pressures (Pa) and return ``(sol_y, sol_z)``."""
        return self.update(load_pressure(p_a, p_b, self.alpha_ab), p_a - p_b)
