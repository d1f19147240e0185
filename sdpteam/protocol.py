"""Constants of the wire protocol that the roles' pure cores need too: this module imports
nothing (sdpteam.messages, which encodes with msgpack, re-exports them)."""

from __future__ import annotations

__all__ = ["PROTOCOL_VERSION", "TERM_WINDOW", "STATUSES", "DIAGNOSTIC_STATUSES", "OUTCOMES"]

#: The wire protocol's version, carried by every message as ``v``; a decoder refuses any other.
#: 3: coordinator terms (Command, Report, Diagnostics). 4: the 'deadline_step' status.
#: 5: positions and velocities of two or three components (3-D teams).
PROTOCOL_VERSION = 5
#: How far above the coordinator term a receiver follows a newer term may be (a newer
#: coordinator takes the term after the highest it has heard of; a counter far ahead cannot
#: lock anyone out).
TERM_WINDOW = 4
#: The controller's epoch statuses (coordinator.controller), and those a Diagnostics record
#: may carry (plus the coordinator's refusal of reports that make no sense together).
STATUSES: tuple[str, ...] = ("optimal", "reduced_step", "deadline_step", "escape", "fallback_hold",
                             "recovering", "uncertified_step", "uncertified_hold")
DIAGNOSTIC_STATUSES: tuple[str, ...] = STATUSES + ("invalid_input",)
#: A run's outcome (summary.json ``outcome``) and the exit code of ``sdpteam world`` and
#: ``sdpteam run`` for it (codes 1-3 are failures of the run itself: interrupted, a stalled
#: lockstep epoch, a team that did not come up; 2 is a refused command line or scenario).
OUTCOMES: dict[str, int] = {"reached": 0, "unfinished": 4, "stalled": 5, "unsafe": 6}
