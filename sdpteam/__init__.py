"""sdpteam: certified SDP control of robot teams, distributed over Zenoh.

This shared package holds what every role needs: errors, scenario loading, message types and
their codec, key expressions, the Zenoh configuration helper and the ``sdpteam`` CLI. It does
not import zenoh at package import time, so the pure cores stay transport-free.
"""

__version__ = "0.1.0"
