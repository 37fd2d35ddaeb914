"""The maRTHS plant behind an OpenFresco generic TCP server: ``plant.Plant``'s
interface (``measure``, ``step``) over the network rig with two actuators
(``engine.rigs.openfresco.OpenFrescoRig``, ``read_vector`` / ``write_vector``),
so ``trial.simulate(..., rig=RemotePlant.connect(host, port))`` runs the
benchmark's closed loop against a controller in another process: the
emulator's maRTHS plant (``eadc rig-emulator --marths``) or a lab's.

Step k as in process: ``step(r_k)`` sends setTrialResponse with both
commands, then getDaqResponse, whose reply is the strokes at t_{k+1}.  The
first ``measure()`` is the reading taken on connect, so the controller
measures once per step here as the plant does in process.
"""
from __future__ import annotations

import numpy as np

from ..rigs.openfresco import OpenFrescoRig
from . import plant

ACTUATORS = 2


class RemotePlant:
    """Two actuators of one controller over OpenFresco's generic TCP protocol.

    Attributes
    ----------
    forces : numpy.ndarray
        Each actuator's force of the last reading, N (the reply's F_1, F_2).
    """

    def __init__(self, rig: OpenFrescoRig):
        if rig.actuators != ACTUATORS:
            raise ValueError(f"the maRTHS plant has {ACTUATORS} actuators; this rig has {rig.actuators}")
        self.rig = rig
        self._first = rig.initial_reading
        self.forces = np.asarray(rig.initial_reading[1], dtype=float)
        self.description = rig.description

    @classmethod
    def connect(cls, host: str, port: int, **options) -> RemotePlant:
        """``OpenFrescoRig.connect`` with two actuators; ``options`` as its
        (data_size, connect_timeout, step_timeout, poll)."""
        return cls(OpenFrescoRig.connect(host, port, actuators=ACTUATORS, **options))

    def measure(self) -> np.ndarray:
        """The strokes now, m: the reading taken on connect the first time,
        a getDaqResponse afterwards."""
        if self._first is not None:
            y, self._first = self._first[0], None
            return np.asarray(y, dtype=float)
        y, self.forces = self.rig.read_vector()
        return y

    def step(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Send the commands ``u`` (m), held over one dt; returns the strokes
        measured at the next sample (m) and the commands' volts."""
        u = np.asarray(u, dtype=float)
        self._first = None
        self.rig.write_vector(u)
        y, self.forces = self.rig.read_vector()
        return y, plant.volts(u)

    def close(self) -> None:
        """End the session (terminate, 99) and close the connection."""
        self.rig.close()

    def __enter__(self) -> RemotePlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
