"""Robot agents: one process per robot (``agents.node``) around a pure core (``agents.core``)."""
