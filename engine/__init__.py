"""eadc-lab engine: the EADC loop of the paper, headless.

Computation only; the engine never imports ``server`` or ``web``.
"""
import hashlib
import os
from pathlib import Path

# One BLAS thread: the realtime loop busy-waits on one core, and a BLAS call
# of the drain (or of anything else in the process) that spreads over every
# core spins against it -- numpy.linalg in the drain ran about 100x slower
# beside the loop.  Set before numpy is imported (the engine is imported
# first by `eadc`); a value the user exported is kept.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

__version__ = "0.1.0"


def _drop_stale_kernels() -> None:
    """Delete the engine's cached numba kernels when any engine source changed.

    numba keys its on-disk cache on the file of each compiled function only,
    so ``loop.run_steps``, which inlines the estimator, the compensator, the
    substructure and the rigs, would keep running their old code after they
    change.  One stamp over all engine sources closes that hole."""
    root = Path(__file__).resolve().parent
    try:
        stamp = hashlib.sha1(b"".join(p.read_bytes() for p in sorted(root.rglob("*.py")))).hexdigest()
        marker = root / "__pycache__" / "kernels.stamp"
        if marker.exists() and marker.read_text() == stamp:
            return
        for cached in root.rglob("__pycache__/*.nb[ic]"):
            cached.unlink(missing_ok=True)
        marker.parent.mkdir(exist_ok=True)
        marker.write_text(stamp)
    except OSError:  # a read-only install: numba then compiles in memory as needed
        pass


def _numba_without_scipy_linalg() -> None:
    """Load numba's array functions with scipy.linalg hidden from them.

    At its first compile numba imports scipy.linalg (0.15-0.3 s) only to
    learn whether an inner product may call BLAS; no kernel of the engine
    uses BLAS, and a run should not pay for it at start-up (``eadc run
    --preset case1`` as a whole process must run at 8x real time).  Later
    imports of scipy.linalg, and numba kernels that do use BLAS, work as
    usual: the module is hidden only while numba looks."""
    import sys

    if "numba.np.arraymath" in sys.modules or "scipy.linalg" in sys.modules:
        return
    sys.modules["scipy.linalg.cython_blas"] = None  # an import of it raises ImportError
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        del sys.modules["scipy.linalg.cython_blas"]


_drop_stale_kernels()
_numba_without_scipy_linalg()
