"""Logging that an adversary cannot turn into a flood: throttled, truncated warnings.

A message that is refused is counted (the counts reach the run's summary) and logged, but a
stream of them must not fill the disk or drown the log: :class:`Throttle` lets the first
few of each kind through, then one per period that says how many were held back, and
:func:`clip` keeps any one line short whatever the message carried.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable

__all__ = ["Throttle", "clip"]

#: The longest text from a message that a log line quotes, characters.
CLIP = 160


def clip(text: object, limit: int = CLIP) -> str:
    """``str(text)`` cut to ``limit`` characters (with a note of how many were cut)."""
    s = str(text)
    return s if len(s) <= limit else f"{s[:limit]}... ({len(s) - limit} more characters)"


class Throttle:
    """Decides which of a repeated warning to log: per key, the first ``burst``, then at
    most one every ``period`` seconds.

    ``throttle(key)`` returns None to stay silent, or the number of warnings of that key held
    back since the last one logged (0 within the burst).
    """

    def __init__(self, burst: int = 5, period: float = 10.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if burst < 0 or not period > 0:
            raise ValueError("Throttle needs burst >= 0 and period > 0")
        self.burst = burst
        self.period = period
        self._clock = clock
        self._state: dict[Hashable, list] = {}  # key -> [logged, held back, last logged at]

    def __call__(self, key: Hashable) -> int | None:
        now = self._clock()
        st = self._state.setdefault(key, [0, 0, -float("inf")])
        if st[0] < self.burst or now - st[2] >= self.period:
            held, st[1] = st[1], 0
            st[0] += 1
            st[2] = now
            return held
        st[1] += 1
        return None
