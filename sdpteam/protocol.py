"""Constants of the wire protocol that the roles' pure cores need too: this module imports
nothing (sdpteam.messages, which encodes with msgpack, re-exports them)."""

from __future__ import annotations

__all__ = ["PROTOCOL_VERSION", "TERM_WINDOW", "STATUSES", "DIAGNOSTIC_STATUSES"]

#: The wire protocol's version, carried by every message as ``v``; a decoder refuses any other.
#: 3: coordinator terms (Command, Report, Diagnostics).
PROTOCOL_VERSION = 3
#: How far above the coordinator term a receiver follows a newer term may be (a newer
#: coordinator takes the term after the highest it has heard of; a counter far ahead cannot
#: lock anyone out).
TERM_WINDOW = 4
#: The controller's epoch statuses (coordinator.controller), and those a Diagnostics record
#: may carry (plus the coordinator's refusal of reports that make no sense together).
STATUSES: tuple[str, ...] = ("optimal", "reduced_step", "escape", "fallback_hold", "recovering",
                             "uncertified_step", "uncertified_hold")
DIAGNOSTIC_STATUSES: tuple[str, ...] = STATUSES + ("invalid_input",)
