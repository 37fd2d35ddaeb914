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
    """Have numba load its array functions with scipy.linalg hidden from them.

    When it loads them (at the first kernel compiled or loaded from its
    cache) numba imports scipy.linalg (0.15-0.3 s) only to learn whether an
    inner product may call BLAS; no kernel of the engine uses BLAS, and a
    run should not pay for it at start-up (``eadc run --preset case1`` as a
    whole process must run at 8x real time).  Later imports of
    scipy.linalg, and numba kernels that do use BLAS, work as usual: the
    module is hidden only while numba looks.

    The hiding waits for numba's own import of ``numba.np.arraymath`` (a
    finder on ``sys.meta_path`` wraps that one module's loading), so a
    command that runs no kernel (``eadc presets``, ``eadc export``, ...)
    does not import numba at all."""
    import importlib.util
    import sys

    if "numba.np.arraymath" in sys.modules:
        return

    class _HideBlas:
        """Finds nothing itself: wraps the loading of numba.np.arraymath."""

        @staticmethod
        def find_spec(name, path=None, target=None):
            if name != "numba.np.arraymath":
                return None
            sys.meta_path.remove(_HideBlas)
            spec = importlib.util.find_spec(name)
            if spec is None or spec.loader is None:
                return spec
            exec_module = spec.loader.exec_module

            def exec_hidden(module):
                if "scipy.linalg" in sys.modules:
                    return exec_module(module)
                sys.modules["scipy.linalg.cython_blas"] = None  # an import of it raises ImportError
                try:
                    return exec_module(module)
                finally:
                    del sys.modules["scipy.linalg.cython_blas"]

            spec.loader.exec_module = exec_hidden
            return spec

    sys.meta_path.insert(0, _HideBlas)


_drop_stale_kernels()
_numba_without_scipy_linalg()
