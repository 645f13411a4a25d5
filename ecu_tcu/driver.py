"""The driver of ``amt-hil shift``: a pedal and one paddle pull at shift speed.

The same driver runs in lockstep (:func:`ecu_tcu.system.run_shift`, reading the
plant's engine speed) and in wall-clock mode (``amt-hil driver --paddle``, reading
the engine speed from the plant's frames): like a driver who hears the engine, it
pulls an upshift paddle when the engine reaches ``shift_speed``, not before
``t_min`` (the KPIs need a reference window of steady acceleration before the
request) and at the latest at ``t_max``; a downshift at ``t_down``. The paddle is
held for ``PADDLE_HOLD`` (the TCU acts on its edge).
"""

from __future__ import annotations

import math

from ecu_tcu.strategies import DriveMode, ShiftRequest

PADDLE_HOLD = 0.05     # s


class PaddleDriver:
    """Driver inputs (DBC signal names, SI) over the time since the plant started."""

    def __init__(self, upshift: bool, pedal: float, shift_speed: float,
                 t_min: float = 0.25, t_max: float = 0.4, t_down: float = 0.2) -> None:
        self.upshift = upshift
        self.pedal = pedal
        self.shift_speed = shift_speed
        self.t_min, self.t_max, self.t_down = t_min, t_max, t_down
        self.t_request = math.inf        # s, when the paddle was pulled

    def inputs(self, t: float, engine_speed: float) -> dict[str, float]:
        if self.t_request == math.inf and (
                (self.upshift and t >= self.t_min
                 and (engine_speed >= self.shift_speed or t >= self.t_max))
                or (not self.upshift and t >= self.t_down)):
            self.t_request = t
        held = self.t_request <= t < self.t_request + PADDLE_HOLD
        req = ShiftRequest.NONE
        if held:
            req = ShiftRequest.UP if self.upshift else ShiftRequest.DOWN
        return {"AcceleratorPedal": self.pedal, "BrakePedal": 0.0, "ShiftRequest": req,
                "DriveMode": DriveMode.SPORT, "RoadGrade": 0.0}
