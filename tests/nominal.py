"""The nominal rigid model of eq. (2) in closed loop with the controller (no MuJoCo).

Used by the controller tests: exact model (so the Lyapunov argument of eq. 14 applies)
and a point-wire toy whose tip sticks to a closed gripper, enough to exercise the
sequencing without the simulated world of sim_backend.
"""

from __future__ import annotations

import numpy as np

from cellctl.control import TwoLevelController


def rk4(arm, q, qd, tau, dt):
    def f(qq, vv):
        return vv, arm.forward_dynamics(qq, vv, tau)

    k1q, k1v = f(q, qd)
    k2q, k2v = f(q + 0.5 * dt * k1q, qd + 0.5 * dt * k1v)
    k3q, k3v = f(q + 0.5 * dt * k2q, qd + 0.5 * dt * k2v)
    k4q, k4v = f(q + dt * k3q, qd + dt * k3v)
    return (q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q),
            qd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v))


def run_point_wires(ctrl: TwoLevelController, wires0: np.ndarray, t_end: float = 8.0,
                    dt: float = 1e-3, disturb=None, q0=None):
    """Closed loop with point wires that stick to a closed gripper within δ_I.

    `disturb(t, wires, held) -> held` may move wires and drop the held one.
    Returns (log dict, final wires)."""
    robot = ctrl.robot
    arm = robot.arm
    q = robot.q_at_pixel(ctrl.home_px, 0.002) if q0 is None else np.array(q0, float)
    qd = np.zeros(3)
    wires = np.array(wires0, float)
    held = None
    log = {"t": [], "phase": [], "target": [], "events": [], "x": [], "x_o": [], "V": [],
           "tau": []}
    closed = False
    t = 0.0
    while t < t_end:
        out = ctrl.step(t, q, qd, wires, closed)
        x = out.x
        if out.grip and not closed:
            closed = True
            d = np.linalg.norm(wires - x, axis=1)
            i = int(np.argmin(d))
            held = i if d[i] <= ctrl._dI else None
        elif not out.grip and closed:
            closed = False
            held = None
        if disturb is not None:
            held = disturb(t, wires, held)
        log["t"].append(t)
        log["phase"].append(out.phase)
        log["target"].append(out.target)
        log["x"].append(x)
        log["x_o"].append(out.x_o)
        log["V"].append(out.V)
        log["tau"].append(out.tau)
        if out.event is not None:
            log["events"].append((t, out.event[0].value, out.event[1]))
        q, qd = rk4(arm, q, qd, out.tau, dt)
        if held is not None:
            wires[held] = robot.image_point(q)
        t += dt
    return log, wires
