"""MCAP recording of a run: the only package that knows the MCAP layout of
a run; everyone else goes through :class:`RecordingWriter`, :func:`load`,
:func:`summary` and :func:`recover`.

- ``layout``: records, schemas, channels and the fixed byte layout of a step;
- ``writer``: ``RecordingWriter`` (and ``RecordingWriteError``, what a full
  disk raises);
- ``reader``: ``load``, ``load_every`` and ``summary``;
- ``recover``: ``recover``, a cut file rewritten as a complete one;
- ``export``: a recording as Parquet, CSV, MATLAB or HDF5 (``eadc export``);
- ``analysis``: ``open``, a recording for analysis in Python (pandas or numpy,
  units, events, config, metrics; chunk by chunk for big files).

The layout (channels, fields, units, metadata records) is described in
``docs/recording.md``; the loop's telemetry row it maps onto the channels is
``engine.telemetry.FIELDS``.
"""
from .layout import FORMAT_VERSION, STATES, TOPICS, RecordingError, RecordingWarning
from .reader import Recording, load, load_every, summary
from .analysis import RecordingFile, open  # noqa: A004 - engine.recording.open, for analysis
from .recover import recover
from .writer import RecordingWriteError, RecordingWriter

__all__ = [
    "RecordingWriter", "RecordingWriteError", "Recording", "RecordingError", "RecordingWarning",
    "load", "load_every", "summary", "recover", "open", "RecordingFile", "TOPICS", "STATES", "FORMAT_VERSION",
]
