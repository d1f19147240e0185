"""Zenoh key expressions of the sdpteam wire protocol.

Every key lives under a prefix (default ``"sdpteam"``), so two teams can share one router by
using different prefixes. Per-robot channels end in the robot id; each has a wildcard form
matching every robot. This module is pure: it does not import zenoh.

==============  ===============================  ===========================
channel         key                              direction
==============  ===============================  ===========================
observation     ``<prefix>/obs/<robot>``         world -> agent
report          ``<prefix>/report/<robot>``      agent -> coordinator
command         ``<prefix>/cmd/<robot>``         coordinator -> agent
applied         ``<prefix>/applied/<robot>``     agent -> world
diagnostics     ``<prefix>/diag``                coordinator -> anyone
control         ``<prefix>/control``             world -> anyone
alive           ``<prefix>/alive/<role>/<name>`` liveliness tokens
state           ``<prefix>/state/report/<robot>`` queryable: the agent's latest report
==============  ===============================  ===========================
"""

from __future__ import annotations

import re

from sdpteam.errors import InvalidInput

__all__ = [
    "DEFAULT_PREFIX",
    "DEFAULT_ENDPOINT",
    "validate_endpoints",
    "ROBOT_CHANNELS",
    "validate_robot_id",
    "validate_prefix",
    "observation",
    "report",
    "command",
    "applied",
    "diagnostics",
    "control",
    "alive",
    "observations_all",
    "reports_all",
    "commands_all",
    "applied_all",
    "alive_all",
    "robot_from_key",
    "state_report",
    "state_reports_all",
]

DEFAULT_PREFIX = "sdpteam"
#: Where clients connect and the router listens unless told otherwise.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

#: Middle segment of each per-robot channel, by channel name.
ROBOT_CHANNELS: dict[str, str] = {
    "observation": "obs",
    "report": "report",
    "command": "cmd",
    "applied": "applied",
}

_ID_RE = re.compile(r"[A-Za-z0-9_-]+")
ID_RE = _ID_RE  # what robot, obstacle and target ids may contain


def _validate_chunk(value: object, what: str) -> str:
    if not isinstance(value, str) or _ID_RE.fullmatch(value) is None:
        raise InvalidInput(
            f"invalid {what} {value!r}: must be a non-empty string of letters, digits, '_' or '-'"
        )
    return value


def validate_endpoints(endpoints: object, what: str) -> list[str]:
    """Return ``endpoints`` as a list if it is a list of zenoh endpoints (``proto/address``).

    Raises:
        InvalidInput: for a bare string (a common slip for a one-element list) or an
            endpoint without a protocol, naming it and ``what`` (e.g. ``"connect"``).
    """
    if isinstance(endpoints, str) or not isinstance(endpoints, (list, tuple)):
        raise InvalidInput(f"{what} must be a list of endpoints, got {endpoints!r}")
    out = list(endpoints)
    for ep in out:
        if not isinstance(ep, str) or "/" not in ep:
            raise InvalidInput(f"invalid {what} endpoint {ep!r}: expected e.g. '{DEFAULT_ENDPOINT}'")
    return out


def validate_robot_id(robot: object) -> str:
    """Return ``robot`` if it is a valid robot id (non-empty, only ``[A-Za-z0-9_-]``).

    Raises:
        InvalidInput: naming the offending id.
    """
    return _validate_chunk(robot, "robot id")


def validate_prefix(prefix: object) -> str:
    """Return ``prefix`` if it is one or more ``/``-separated ``[A-Za-z0-9_-]+`` chunks.

    Wildcards (``*``, ``**``), empty chunks and leading or trailing ``/`` are rejected.

    Raises:
        InvalidInput: naming the offending prefix.
    """
    if not isinstance(prefix, str) or not all(
        _ID_RE.fullmatch(chunk) for chunk in prefix.split("/")
    ):
        raise InvalidInput(
            f"invalid key prefix {prefix!r}: must be '/'-separated chunks of letters, "
            "digits, '_' or '-'"
        )
    return prefix


def _robot_key(channel: str, robot: str, prefix: str) -> str:
    return f"{validate_prefix(prefix)}/{ROBOT_CHANNELS[channel]}/{validate_robot_id(robot)}"


def _robot_wildcard(channel: str, prefix: str) -> str:
    return f"{validate_prefix(prefix)}/{ROBOT_CHANNELS[channel]}/*"


def observation(robot: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Key of the world's observations for ``robot``: ``<prefix>/obs/<robot>``."""
    return _robot_key("observation", robot, prefix)


def report(robot: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Key of ``robot``'s reports to the coordinator: ``<prefix>/report/<robot>``."""
    return _robot_key("report", robot, prefix)


def command(robot: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Key of the coordinator's commands to ``robot``: ``<prefix>/cmd/<robot>``."""
    return _robot_key("command", robot, prefix)


def applied(robot: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Key of the velocities ``robot`` applied, for the world: ``<prefix>/applied/<robot>``."""
    return _robot_key("applied", robot, prefix)


def diagnostics(prefix: str = DEFAULT_PREFIX) -> str:
    """Key of the coordinator's per-epoch diagnostics: ``<prefix>/diag``."""
    return f"{validate_prefix(prefix)}/diag"


def control(prefix: str = DEFAULT_PREFIX) -> str:
    """Key of the world's start/tick/stop announcements: ``<prefix>/control``."""
    return f"{validate_prefix(prefix)}/control"


def alive(role: str, name: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Liveliness-token key of process ``name`` in ``role``: ``<prefix>/alive/<role>/<name>``.

    ``role`` is e.g. ``"world"``, ``"agent"``, ``"coordinator"`` or ``"router"``; both
    ``role`` and ``name`` follow the robot-id rules.
    """
    return (
        f"{validate_prefix(prefix)}/alive/{_validate_chunk(role, 'role')}/"
        f"{_validate_chunk(name, 'process name')}"
    )


def observations_all(prefix: str = DEFAULT_PREFIX) -> str:
    """Wildcard over every robot's observations: ``<prefix>/obs/*``."""
    return _robot_wildcard("observation", prefix)


def reports_all(prefix: str = DEFAULT_PREFIX) -> str:
    """Wildcard over every robot's reports: ``<prefix>/report/*``."""
    return _robot_wildcard("report", prefix)


def commands_all(prefix: str = DEFAULT_PREFIX) -> str:
    """Wildcard over every robot's commands: ``<prefix>/cmd/*``."""
    return _robot_wildcard("command", prefix)


def applied_all(prefix: str = DEFAULT_PREFIX) -> str:
    """Wildcard over every robot's applied velocities: ``<prefix>/applied/*``."""
    return _robot_wildcard("applied", prefix)


def alive_all(role: str | None = None, prefix: str = DEFAULT_PREFIX) -> str:
    """Wildcard over liveliness tokens: ``<prefix>/alive/<role>/*``, or ``<prefix>/alive/**``
    when ``role`` is None."""
    base = f"{validate_prefix(prefix)}/alive"
    if role is None:
        return f"{base}/**"
    return f"{base}/{_validate_chunk(role, 'role')}/*"


def state_report(robot: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Key of ``robot``'s agent's queryable answering its latest report:
    ``<prefix>/state/report/<robot>`` (a coordinator that starts or takes over mid-run asks it
    instead of waiting for messages sent once)."""
    return f"{validate_prefix(prefix)}/state/report/{validate_robot_id(robot)}"


def state_reports_all(prefix: str = DEFAULT_PREFIX) -> str:
    """Wildcard over every agent's report queryable: ``<prefix>/state/report/*``."""
    return f"{validate_prefix(prefix)}/state/report/*"


def robot_from_key(key: str, prefix: str = DEFAULT_PREFIX) -> str:
    """The robot id at the end of a concrete per-robot key, e.g. ``"sdpteam/cmd/r1"`` -> ``"r1"``.

    Raises:
        InvalidInput: if ``key`` is not ``<prefix>/<channel>/<robot>`` for a per-robot
            channel and a valid robot id.
    """
    head = f"{validate_prefix(prefix)}/"
    key = str(key)
    if key.startswith(head):
        parts = key[len(head):].split("/")
        if len(parts) == 2 and parts[0] in ROBOT_CHANNELS.values():
            return validate_robot_id(parts[1])
    raise InvalidInput(f"key {key!r} is not a per-robot key under prefix {prefix!r}")
