"""Last stage before the drives: reject non-finite torque, limit each axis.

Each axis is clipped to ±tau_max on its own (a drive enforces its own limit the
same way). A non-finite value anywhere is a fault: the whole command becomes zero.
"""

from __future__ import annotations


def limit_torque(tau: tuple, tau_max: tuple) -> tuple[tuple, bool]:
    """(limited τ, ok) from the first three values of `tau`. ok is False when any
    component was NaN or ±Inf."""
    t0, t1, t2 = tau[0], tau[1], tau[2]
    chk = t0 + t1 + t2
    if chk - chk != 0.0:  # NaN or ±Inf (inf − inf is NaN)
        return (0.0, 0.0, 0.0), False
    m0, m1, m2 = tau_max
    return ((m0 if t0 > m0 else (-m0 if t0 < -m0 else t0)),
            (m1 if t1 > m1 else (-m1 if t1 < -m1 else t1)),
            (m2 if t2 > m2 else (-m2 if t2 < -m2 else t2))), True
