"""One campaign sample, as a Dask worker runs it: a headless fast run.

This is the function the workers import (``engine.campaign.worker``), so a
worker needs eadc-lab installed, the same version as the client; it needs
no file of the client's (a rehearsal's identified model travels in the
config).

A server passes its data folders (``eadc serve --data-dir``): the sample's
``excitation.file`` is then read under the same rule as a REST run's
(``engine.files.read_user_file``), on every worker, local or remote (a
remote worker looks the folders up by the same paths on its own machine).
"""
from __future__ import annotations

import os
import socket
import time


def run_sample(config: dict, keep_dir: str | None = None, data_dirs: list[str] | None = None) -> dict:
    """Run one sample; never raises: a failure is a row with its error.

    Parameters
    ----------
    config : dict
        The resolved run config (``RunConfig.model_dump(mode="json")``).
    keep_dir : str, optional
        Record the run's MCAP file into this folder; none: no file.
    data_dirs : list of str, optional
        The only folders ``excitation.file`` may name (a server's); none:
        any file this process can read (``eadc campaign``).

    Returns
    -------
    dict
        ``state``, ``reason``, ``metrics``, ``recording``, ``sample_wall_s``,
        ``worker`` (host:pid) and ``version`` (this worker's engine).
    """
    from .. import __version__

    t0 = time.perf_counter()
    row = {"worker": f"{socket.gethostname()}:{os.getpid()}", "version": __version__}
    try:
        from ..config import stored_config
        from ..run import Run

        cfg = stored_config(config)   # a store written before the tagged unions holds every kind's fields
        status = Run(cfg, out_dir=keep_dir, record=keep_dir is not None, data_dirs=data_dirs).execute()
        row.update(state=status["state"], reason=status["reason"], metrics=status["metrics"],
                   recording=status["recording"])
    except Exception as exc:  # a sample that fails is a row, never a dead campaign
        row.update(state="failed", reason=f"{type(exc).__name__}: {exc}", metrics={}, recording=None)
    row["sample_wall_s"] = time.perf_counter() - t0
    return row
