"""The maRTHS control plant: a 2 x 2 transfer matrix from the two actuators'
commands to their measured strokes (``fcn_build_uncert_plant.m``).

    y1 = H11 u1 + H12 u2,   y2 = H21 u1 + H22 u2      (m/m; the benchmark works in mm)

Each entry is zeros/poles/gain in rad/s, and every entry also has the frame's
pole pair (-50 +/- 63j) 2 pi:

| entry | zeros | other poles | k |
|---|---|---|---|
| H11 | -120 2pi, -90 2pi | -2.65 2pi, -40 2pi | 2165.2 |
| H21 | as H11 | as H11 | 349.95 |
| H12 | -3 2pi | -3.5 2pi, -18.5 2pi | 4.5394e6 |
| H22 | -5 2pi | as H12 | 1.9238e7 |

Uncertain draws (``draw``): each parameter p becomes p (1 + c N(0, 1)), with
c = 0.055 for the H11/H21 zeros, 0.06 for their real poles, 0.03 for the
H12/H22 zeros and poles and 0.05 for the frame pole (its real and imaginary
parts by the same factor; the conjugate follows), in the script's order
(``_DRAW_ORDER``), one N(0, 1) each from ``numpy.random.default_rng(seed)``;
then each entry's gain is rescaled so that its magnitude at 0.01 Hz (the
script's first frequency) is the nominal entry's.

The benchmark's nominal trial uses an identified state-space model stored as
a MATLAB object (``ID_Control_plant_100Hz.mat``), which scipy cannot read;
the nominal plant here is the zpk model above, from which the script draws.

Measurement (``Plant``), as the benchmark's "CONTROL PLANT" block does it:

* noise: a Band-Limited White Noise block of noise power 1.5e-7 mm^2 s
  (``rms_noise_DT``) at dt adds N(0, 1.5e-7 / dt) mm^2 to each stroke,
  i.e. an RMS of sqrt(1.5e-7 / dt) mm = 0.0124 mm at dt = 1/1024 s;
* quantisation: the benchmark defines an 18-bit interval ``quantize_int =
  1 / 2^18`` (S1_Input_Data.m) but no block of its model applies it.  Here
  it is applied to the measured strokes with that interval in the
  benchmark's unit, 2^-18 mm = 3.8 nm: the script gives the interval, not a
  full scale, so this assumes the full scale of 1 mm it implies; at
  0.03 % of the noise's RMS it changes nothing measurable;
* volts: a command u (mm) is sent as u / (c_i g_i) - o_i / g_i volts, with
  the voltage-to-displacement gains g = 7.4921, 7.3907 mm/V, offsets
  o = 0.0092, -0.0059 mm and correction gains c = 1.053, 1.055; a trial
  whose volts pass 3.8 V is not realizable.  The benchmark saturates the
  volts only for that check: the plant receives the command unsaturated,
  and so it does here unless ``clip`` is set.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy import signal

TWO_PI = 2 * np.pi
DT = 1.0 / 1024
"""The benchmark's sample interval, s."""


@dataclass(frozen=True)
class Parameters:
    """Zeros, poles (rad/s) and gains of the four entries.

    h1_zeros, h1_poles : the H11/H21 zeros and real poles
    h12_zero, h22_zero : the H12 and H22 zeros
    h2_poles : the H12/H22 real poles
    frame_pole : the frame's pole with the positive imaginary part
    gains : k of H11, H21, H12, H22 (before any rescaling)
    """

    h1_zeros: tuple[float, float] = (-120 * TWO_PI, -90 * TWO_PI)
    h1_poles: tuple[float, float] = (-2.65 * TWO_PI, -40 * TWO_PI)
    h12_zero: float = -3 * TWO_PI
    h22_zero: float = -5 * TWO_PI
    h2_poles: tuple[float, float] = (-3.5 * TWO_PI, -18.5 * TWO_PI)
    frame_pole: complex = (-50 + 63j) * TWO_PI
    gains: tuple[float, float, float, float] = (2165.2, 349.95, 4.5394e6, 1.9238e7)

    def entries(self) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
        """(zeros, poles, k) of H11, H21, H12, H22, k as given (not rescaled)."""
        frame = [self.frame_pole, np.conj(self.frame_pole)]
        p1 = np.array([*self.h1_poles, *frame])
        p2 = np.array([*self.h2_poles, *frame])
        z1 = np.array(self.h1_zeros, dtype=complex)
        k11, k21, k12, k22 = self.gains
        return {"H11": (z1, p1, k11), "H21": (z1, p1, k21),
                "H12": (np.array([self.h12_zero], dtype=complex), p2, k12),
                "H22": (np.array([self.h22_zero], dtype=complex), p2, k22)}


NOMINAL = Parameters()
ENTRIES = ("H11", "H21", "H12", "H22")
LOW_FREQUENCY = 0.01 * TWO_PI
"""Where a draw's gain is matched to the nominal magnitude, rad/s (the script's first frequency)."""

# (field, index or None, c): the order in which the script draws, one N(0, 1) each
_DRAW_ORDER = (
    ("h1_zeros", 0, 0.055), ("h1_zeros", 1, 0.055),
    ("h1_poles", 0, 0.06), ("h1_poles", 1, 0.06),
    ("frame_pole", None, 0.05),
    ("h12_zero", None, 0.03),
    ("h2_poles", 0, 0.03), ("h2_poles", 1, 0.03),
    ("h22_zero", None, 0.03),
)


def magnitude(zeros, poles, k, w: float = LOW_FREQUENCY) -> float:
    """|H(jw)| of a zpk entry."""
    s = 1j * w
    return float(abs(k * np.prod(s - zeros) / np.prod(s - poles)))


def dc_gain(zeros, poles, k) -> float:
    """H(0) of a zpk entry."""
    return float((k * np.prod(-zeros) / np.prod(-poles)).real)


def draw(seed: int) -> Parameters:
    """An uncertain plant: each parameter p (1 + c N(0, 1)), seeded, then
    every gain rescaled to the nominal entry's magnitude at 0.01 Hz."""
    rng = np.random.default_rng(seed)
    values = {name: getattr(NOMINAL, name) for name, _, _ in _DRAW_ORDER}
    for name, index, c in _DRAW_ORDER:
        factor = 1.0 + c * rng.standard_normal()
        if index is None:
            values[name] = values[name] * factor
        else:
            v = list(values[name])
            v[index] = v[index] * factor
            values[name] = tuple(v)
    drawn = replace(NOMINAL, **values)
    nominal, new = NOMINAL.entries(), drawn.entries()
    gains = tuple(new[e][2] * magnitude(*nominal[e]) / magnitude(*new[e]) for e in ENTRIES)
    return replace(drawn, gains=gains)


def dc_gains(p: Parameters) -> np.ndarray:
    """The plant's 2 x 2 DC gain [[H11, H12], [H21, H22]](0)."""
    e = p.entries()
    return np.array([[dc_gain(*e["H11"]), dc_gain(*e["H12"])],
                     [dc_gain(*e["H21"]), dc_gain(*e["H22"])]])


def continuous(p: Parameters) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One MIMO (A, B, C, D) from the four SISO entries (scipy ``zpk2ss``):
    the states of H11, H21, H12, H22 side by side, input 1 driving H11 and
    H21, input 2 H12 and H22, output i summing Hi1 and Hi2."""
    blocks = {name: signal.zpk2ss(z, pl, k) for name, (z, pl, k) in p.entries().items()}
    sizes = [blocks[e][0].shape[0] for e in ENTRIES]
    n = sum(sizes)
    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    C = np.zeros((2, n))
    D = np.zeros((2, 2))
    # entry -> (output row, input column)
    where = {"H11": (0, 0), "H21": (1, 0), "H12": (0, 1), "H22": (1, 1)}
    at = 0
    for e, size in zip(ENTRIES, sizes):
        a, b, c, d = blocks[e]
        row, col = where[e]
        A[at:at + size, at:at + size] = a.real
        B[at:at + size, col] = b[:, 0].real
        C[row, at:at + size] = c[0].real
        D[row, col] = d[0, 0].real
        at += size
    return A, B, C, D


def discrete(p: Parameters, dt: float = DT):
    """(Ad, Bd, Cd, Dd) of ``continuous`` under a zero-order hold at dt (scipy ``cont2discrete``)."""
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete(continuous(p), dt, method="zoh")
    return Ad, Bd, Cd, Dd


NOISE_POWER_MM2S = 1.5e-7
"""The benchmark's ``rms_noise_DT``: the Band-Limited White Noise block's noise power, mm^2 s."""
QUANTUM_MM = 1.0 / 2 ** 18
"""The benchmark's ``quantize_int``, mm (module docstring)."""
V2D_GAIN_MM_PER_V = np.array([7.4921, 7.3907])
V2D_OFFSET_MM = np.array([0.0092, -0.0059])
CORRECTION_GAIN = np.array([1.053, 1.055])
SATURATION_V = 3.8


def noise_rms(dt: float = DT) -> float:
    """RMS of the noise on each measured stroke, m: sqrt(noise power / dt)."""
    return float(np.sqrt(NOISE_POWER_MM2S / dt)) * 1e-3


def volts(u: np.ndarray) -> np.ndarray:
    """The command voltages for commands ``u`` (m), as the benchmark converts them."""
    return (np.asarray(u) * 1e3 / CORRECTION_GAIN - V2D_OFFSET_MM) / V2D_GAIN_MM_PER_V


def command_limits() -> tuple[np.ndarray, np.ndarray]:
    """The commands (m) at -3.8 V and +3.8 V, per actuator."""
    def at(v):
        return (v * V2D_GAIN_MM_PER_V + V2D_OFFSET_MM) * CORRECTION_GAIN * 1e-3
    return at(-SATURATION_V), at(SATURATION_V)


@dataclass
class Plant:
    """The control plant stepped at dt: two commands in, two measured strokes out.

    Parameters
    ----------
    parameters : NOMINAL or a ``draw``
    dt : sample interval, s
    seed : the noise's seed (None: no noise)
    quantise : round the measured strokes to ``QUANTUM_MM``
    clip : saturate the commands at +-3.8 V before the plant (the benchmark does not)
    """

    parameters: Parameters = NOMINAL
    dt: float = DT
    seed: int | None = None
    quantise: bool = True
    clip: bool = False
    x: np.ndarray = field(init=False)

    def __post_init__(self):
        self.Ad, self.Bd, self.Cd, self.Dd = discrete(self.parameters, self.dt)
        self.x = np.zeros(self.Ad.shape[0])
        self._rng = None if self.seed is None else np.random.default_rng(self.seed)
        self._noise = noise_rms(self.dt)
        self._lo, self._hi = command_limits()

    def step(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hold the commands ``u`` (m) over one dt; returns the measured strokes
        at the next sample (m) and the commands' volts (before any clip)."""
        v = self.advance(u)
        return self.measure(), v

    def advance(self, u: np.ndarray) -> np.ndarray:
        """Hold the commands ``u`` (m) over one dt, measuring nothing (the
        emulator measures on getDaqResponse); returns their volts."""
        u = np.asarray(u, dtype=float)
        v = volts(u)
        if self.clip:
            u = np.clip(u, self._lo, self._hi)
        # D = 0 for every entry (each is strictly proper): y_{k+1} = C x_{k+1}
        self.x = self.Ad @ self.x + self.Bd @ u
        return v

    def measure(self) -> np.ndarray:
        """The strokes now, with noise and quantisation, m."""
        y = self.Cd @ self.x
        if self._rng is not None:
            y = y + self._noise * self._rng.standard_normal(2)
        if self.quantise:
            q = QUANTUM_MM * 1e-3
            y = np.round(y / q) * q
        return y


def build(seed: int | None, noise_seed: int | None, clip: bool = False, dt: float = DT) -> Plant:
    """The plant of a test: the nominal one (``seed`` None) or the draw of
    ``seed``, its noise seeded by ``noise_seed`` (None: no noise)."""
    return Plant(NOMINAL if seed is None else draw(seed), dt=dt, seed=noise_seed, clip=clip)


def describe(seed: int | None, noise_seed: int | None, clip: bool = False) -> str:
    """'nominal, noise seed 123' and the like, for a session or a recording."""
    which = "nominal" if seed is None else f"uncertain draw {seed}"
    noise = "no noise" if noise_seed is None else f"noise seed {noise_seed}"
    return f"{which}, {noise}{', clipped at 3.8 V' if clip else ''}"


@dataclass
class Ideal:
    """Perfect actuators, the floor of every criterion: the strokes are the
    commands, at once, without noise (``Plant``'s interface)."""

    y: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def step(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.y = np.array(u, dtype=float)
        return self.measure(), volts(self.y)

    def measure(self) -> np.ndarray:
        return self.y.copy()
