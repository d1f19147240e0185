"""The one error hierarchy of sdpteam.

Infeasibility, an uncertified step or a fallback are *results*, never exceptions. Exceptions
are for input that cannot be interpreted at all.
"""

from __future__ import annotations


class SdpteamError(Exception):
    """Base class of every error sdpteam raises on purpose."""


class InvalidInput(SdpteamError, ValueError):
    """Input that is malformed: wrong shape, NaN, a negative speed, an unknown option.

    The message names the field, robot or pair at fault.
    """


class ScenarioError(InvalidInput):
    """A scenario file that cannot be loaded; the message names the file and the field."""


class ProtocolError(SdpteamError, ValueError):
    """A wire message that cannot be decoded: wrong schema, version, type or value."""
