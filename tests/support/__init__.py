"""Helpers the test modules share (tests/conftest.py puts tests/ on the
path, so they import as ``support.<module>``): the real server
(``serving``), the browser (``browser``) and viewer (``viewer_page``),
recordings written quickly (``recordings``), the app in process (``app``),
the rig emulator (``emulators``), the safe state (``safety``) and the
envelope check (``envelope``).  No test module imports another."""
