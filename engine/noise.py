"""A small seeded Gaussian generator usable inside compiled kernels.

Simulated rigs draw their measurement noise from it so that the fast kernel
and the per-step Python path see the same stream.  State: a uint64 array of
length 2 (the splitmix64 counter; the second word is spare).
"""
import numpy as np
from numba import njit, uint64

_GOLDEN = uint64(0x9E3779B97F4A7C15)
_M1 = uint64(0xBF58476D1CE4E5B9)
_M2 = uint64(0x94D049BB133111EB)


def new_state(seed: int) -> np.ndarray:
    s = np.zeros(2, dtype=np.uint64)
    s[0] = (int(seed) * 0x2545F4914F6CDD1D + 1) % (1 << 64)  # Python ints: no overflow warning
    return s


@njit(cache=True, nogil=True)
def uniform(state):
    """Uniform in (0, 1) from splitmix64."""
    state[0] += _GOLDEN
    z = state[0]
    z = (z ^ (z >> uint64(30))) * _M1
    z = (z ^ (z >> uint64(27))) * _M2
    z = z ^ (z >> uint64(31))
    return ((z >> uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@njit(cache=True, nogil=True)
def gauss(state):
    """Standard normal by Box-Muller (one of the pair; simple beats fast here)."""
    u1 = uniform(state)
    u2 = uniform(state)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)
