"""The maRTHS plant served over OpenFresco's generic TCP protocol
(``eadc rig-emulator --marths``): one controller with two actuators, the
controller side of ``ECGenericTCP`` with vectors.

A session's client sends the handshake ``[2,0,0,0,0, 2,0,0,2,0, data_size]``
(``engine.rigs.openfresco.sizes(2)``; a client that reads no forces,
``[2,0,0,0,0, 2,0,0,0,0, ...]``, is served too) and gets a fresh plant at
rest (``plant.Plant``: the nominal or a seeded draw, the noise seeded, the
strokes quantised), then per message:

    setTrialResponse (3)   hold u = [1], [2] for one dt (``Plant.advance``)
    getDaqResponse (6)     reply y_1, y_2 measured now (``Plant.measure``), then
                           F_1, F_2: the frame's restoring force at the loaded
                           node shared by the coupler, J^-T (X force, theta moment)
    terminate (99)         end of the session (98, shutdown, too)
    1, 2, 4, 5             accepted, nothing to do

The plant measures once per getDaqResponse, as ``trial.simulate`` measures
once per step in process, so a trial over the network draws the same noise
and gives the same strokes to the bit.  The forces are those a load cell
would read from the benchmark's frame model (``frame.Feedback``, as the
trial and a run compute the force they feed back), times
``Spec.specimen_scale`` (``--specimen-scale``: a specimen that is not the
model, which only a client feeding back measured forces sees).

Python steps this loop (not compiled): the plant is numpy's, as in
``trial.simulate``.  The emulator's faults (``engine.emulator.Faults``) are
injected as the one-actuator rig's are (``engine.rigs.serving``), counted
in commands (setTrialResponse) of the session: from the Nth on, a
getDaqResponse drops the connection, or gets no reply (a stall), or
replies NaN or the out-of-range value for the strokes of ``actuator`` (1
or 2; None: both); every reply waits the latency plus up to the jitter.
A faulted stroke is only the one reported: the plant and the frame's
force are those of the true strokes.
"""
from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..rigs.openfresco import (
    CODE_NAMES,
    COMMIT_STATE,
    DTYPE,
    EXECUTE,
    GET_DAQ_RESPONSE,
    OPEN,
    SET_TRIAL_RESPONSE,
    SETUP,
    SHUTDOWN,
    TERMINATE,
    sizes,
)
from . import frame, plant

ACTUATORS = 2
TICK = 0.2   # s: how often a quiet session looks whether the emulator is shutting down


@dataclass(frozen=True)
class Spec:
    """The plant each session gets: ``draw`` None for the nominal plant or
    the seed of ``plant.draw``; ``noise_seed`` the measurement noise's (None:
    no noise; the benchmark's nominal trial seeds it with 123); ``clip``
    the commands at +-3.8 V (the benchmark does not); ``specimen_scale``
    the load cells' reading over the frame model's force: a specimen
    stiffer (> 1) or softer than the model, which a client with
    rig.feedback = model does not see."""

    draw: int | None = None
    noise_seed: int | None = 123
    clip: bool = False
    specimen_scale: float = 1.0

    def build(self) -> plant.Plant:
        return plant.build(self.draw, self.noise_seed, self.clip)

    def describe(self) -> str:
        scale = "" if self.specimen_scale == 1.0 else f", load cells at {self.specimen_scale:g} x the frame model's"
        return (f"the maRTHS plant ({plant.describe(self.draw, self.noise_seed, self.clip)}{scale}), "
                f"{ACTUATORS} actuators, dt = 1/{round(1 / plant.DT)} s")


def accepts(ctrl: tuple[int, ...], daq: tuple[int, ...], data_size: int) -> bool:
    """A handshake this plant can serve: two actuators in displacement
    control reading their displacements, and their forces or none."""
    want_ctrl, want_daq = sizes(ACTUATORS)
    return (ctrl == want_ctrl and daq[:3] == want_daq[:3] and daq[3] in (0, ACTUATORS) and daq[4] == 0
            and 2 * ACTUATORS <= data_size)


def expected(max_data_size: int) -> str:
    ctrl, daq = sizes(ACTUATORS)
    shown = ",".join(map(str, ctrl)) + ", " + ",".join(map(str, daq))
    return (f"[{shown}, data_size] (the maRTHS plant: {ACTUATORS} actuators in displacement control; "
            f"DAQ disp and force; data_size {2 * ACTUATORS}..{max_data_size})")


def _after(count: int | None, commands: int) -> bool:
    """A fault set for the ``count``-th command on is on."""
    return count is not None and commands >= count


def serve(conn: socket.socket, spec: Spec, data_size: int, say: Callable[[str], None],
          log: Callable[[int, float, np.ndarray], None], stopping: Callable[[], bool],
          idle_timeout: float, faults, rng: np.random.Generator) -> None:
    """One session on ``conn`` (handshake done and accepted): messages until
    the client ends it or closes, ``stopping()`` (checked every
    ``TICK``), or nothing has come for ``idle_timeout`` s (TimeoutError).
    ``log(seq, code, values)`` gets every message received; ``say`` the
    session's lines; ``faults`` an ``engine.emulator.Faults`` (module
    docstring), ``rng`` the jitter's."""
    conn.settimeout(TICK)
    which = slice(None) if faults.actuator is None else faults.actuator - 1
    stalled = False
    last = time.monotonic()
    rig = spec.build()
    feedback = frame.Feedback(rig.dt)
    msg = np.zeros(data_size, dtype=DTYPE)
    view = memoryview(msg).cast("B")
    reply = np.zeros(data_size, dtype=DTYPE)
    u = np.zeros(ACTUATORS)
    commands = seq = 0
    while True:
        got = 0
        while got < len(view):
            try:
                n = conn.recv_into(view[got:], len(view) - got)
            except TimeoutError:
                if stopping():
                    say("the emulator is shutting down: closing")
                    return
                if time.monotonic() - last > idle_timeout:
                    raise
                continue
            if n == 0:
                say(f"the client closed the connection after {commands} commands"
                    + (f" (in a message, {got} bytes)" if got else ""))
                return
            got += n
            last = time.monotonic()
        seq += 1
        code = msg[0]
        log(seq, float(code), msg[1:1 + ACTUATORS].copy())
        if code == SET_TRIAL_RESPONSE:
            commands += 1
            new = msg[1:1 + ACTUATORS]
            if np.all(np.isfinite(new)):
                u = new.copy()
            else:
                say(f"non-finite command {new.tolist()} ignored: holding u = {u.tolist()} m")
            rig.advance(u)
        elif code == GET_DAQ_RESPONSE:
            if _after(faults.drop_after, commands):
                say(f"fault: dropping the connection after {commands} commands")
                return
            if _after(faults.stall_after, commands):
                if not stalled:
                    say(f"fault: stalling after {commands} commands (no more replies)")
                    stalled = True
                continue
            y = rig.measure()
            reply[:ACTUATORS] = y
            reply[ACTUATORS:2 * ACTUATORS] = spec.specimen_scale * feedback(y)[1]
            if _after(faults.nan_after, commands):
                reply[:ACTUATORS][which] = np.nan
            if _after(faults.out_of_range_after, commands):
                reply[:ACTUATORS][which] = faults.out_of_range_value
            delay = faults.latency + (faults.jitter * rng.uniform() if faults.jitter > 0 else 0.0)
            if delay > 0:
                time.sleep(delay)
            conn.sendall(reply.tobytes())
        elif code in (TERMINATE, SHUTDOWN):
            say(f"{CODE_NAMES[int(code)]} ({int(code)}) after {commands} commands; last command "
                f"u = {u.tolist()} m")
            return
        elif code in (OPEN, SETUP, EXECUTE, COMMIT_STATE):
            continue
        else:
            say(f"unknown message code {code:g} ignored")
