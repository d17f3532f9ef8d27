"""The simulated world as another process sees it: the geometry the control process
published at a camera exposure instant, with the few methods the renderer and the
`sim` camera driver use (`n_wires`, `t`, `wire_points_xy`, `tool_px`,
`gripper_closed`). Rendering thus runs in the vision process, never in the 1 kHz one.
"""

from __future__ import annotations

import numpy as np


class WorldView:
    def __init__(self, n_wires: int, points_per_wire: int):
        self.n_wires = n_wires
        self.points_per_wire = points_per_wire
        self.t = 0.0
        self.gripper_closed = False
        self._tool = np.zeros(2)
        self._points = np.zeros((n_wires, points_per_wire, 2))
        self._tips = np.zeros((n_wires, 2))

    def update(self, t: float, tool_px, gripper_closed: bool, points_m, tips_px) -> None:
        self.t = float(t)
        self._tool[:] = tool_px
        self.gripper_closed = bool(gripper_closed)
        self._points[:] = np.asarray(points_m).reshape(self._points.shape)
        self._tips[:] = np.asarray(tips_px).reshape(self._tips.shape)

    def wire_points_xy(self, i: int) -> np.ndarray:
        return self._points[i]

    def tool_px(self) -> np.ndarray:
        return self._tool.copy()

    def tips_px(self) -> np.ndarray:
        return self._tips.copy()
