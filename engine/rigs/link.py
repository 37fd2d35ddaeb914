"""``RigLinkError``: the rig cannot be reached any more.

Its own module so that a rig module (``engine.rigs.openfresco``) raises it
without importing the package that imports that rig module (the package
re-exports it as ``engine.rigs.RigLinkError``)."""
from __future__ import annotations


class RigLinkError(ConnectionError):
    """The rig cannot be reached any more: a step timed out, the connection
    was lost, or the peer's reply is not a reply.  No command can reach the
    rig after this, so the run ends at once (no safe state).

    The message names the rig (host and port) and what happened; ``values``
    holds the same as data for the run's event (``host``, ``port``,
    ``what``, ...)."""

    def __init__(self, message: str, **values):
        super().__init__(message)
        self.values = values
