"""eadc-lab engine: the EADC loop of the paper, headless.

Computation only; the engine never imports ``server`` or ``web``.
"""
__version__ = "0.1.0"
