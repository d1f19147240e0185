"""Physical bounds on every number that enters the team: a value beyond these is refused
where it enters (scenario loader, message decoder, controller input) with an error that
names the field, before it reaches any arithmetic.

The bounds are far beyond any robot team (a coordinate of a thousand kilometres, a speed of
Mach 3) and far below where the certificates' arithmetic could overflow: squared
coordinates stay below 1e13 and products of speeds and times below 1e12, so every swept
distance and Laplacian entry is finite. A value that is finite but absurd (1e160 m/s) is
therefore an input error, never an overflow to inf inside a certificate.
"""

from __future__ import annotations

import math

#: |x|, |y| of any position, metres.
MAX_COORDINATE = 1.0e6
#: any linear speed or velocity component, m/s.
MAX_SPEED = 1.0e3
#: any acceleration bound, m/s^2 (infinity is allowed where it means "no bound").
MAX_ACCEL = 1.0e4
#: any turn rate, rad/s (infinity is allowed for an unlimited turn rate).
MAX_TURN_RATE = 1.0e3
#: any tolerance, range or radius, metres.
MAX_DISTANCE = 1.0e4
#: any angle (a heading before wrapping), radians.
MAX_ANGLE = 1.0e3
#: any time or duration, seconds.
MAX_TIME = 1.0e9

#: field kind -> (bound, unit), for messages and error texts
BOUNDS = {
    "coordinate": (MAX_COORDINATE, "m"),
    "speed": (MAX_SPEED, "m/s"),
    "accel": (MAX_ACCEL, "m/s^2"),
    "turn_rate": (MAX_TURN_RATE, "rad/s"),
    "distance": (MAX_DISTANCE, "m"),
    "angle": (MAX_ANGLE, "rad"),
    "time": (MAX_TIME, "s"),
}


def beyond(value: float, kind: str, *, allow_inf: bool = False) -> str | None:
    """Why ``value`` is not a physical ``kind`` (magnitude above its bound), or None."""
    bound, unit = BOUNDS[kind]
    v = float(value)
    if math.isinf(v) and allow_inf and v > 0:  # pragma: no mutate (v is +-inf here: > 0, >= 0 and > 1 agree)
        return None
    if not math.isfinite(v) or abs(v) > bound:
        return f"{value!r} is beyond the physical bound of {bound:g} {unit}"
    return None
