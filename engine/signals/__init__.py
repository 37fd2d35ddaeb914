"""What drives a test: the desired displacement ``d`` or the ground motion ``xg_dd``.

The left-hand end of the paper's Fig. 2.  Either the run prescribes ``d``
directly (a sine, as in Sim 3 and tests A-C, or a band-limited white noise,
as in Sim 1-2), or it feeds a ground acceleration ``xg_dd`` into the
numerical substructure, which turns it into ``d`` (Sect. 4, cases 1-2).

Everything here is a pure function of numbers and arrays; ``make_excitation``
is the one factory that turns an ``ExcitationConfig`` into samples on the
run's grid ``t_k = k dt``.

Ground motions come from

- a PEER strong-motion ``.AT2`` file (``read_at2``), units g;
- a one- or two-column text/CSV file (``read_text``), units g or m/s^2;
- the embedded synthetic accelerogram (``synthetic_accelerogram``): seeded
  Kanai-Tajimi / Clough-Penzien filtered white noise under an envelope, the
  stand-in for the paper's Friuli 1976 record (near-field, rich in 2-5 Hz).

Accelerations are held in m/s^2 throughout; ``G`` converts from g.
"""
from .factory import Excitation, make_excitation
from .laws import NOISE_FILTER_ORDER, band_limited_noise, fade_in, sine
from .records import (MAX_LINES, RECORD_DT, G, GroundMotion, SignalFileError, read_at2, read_text, resample,
                      scale_to_pga)
from .synthetic import (CP_DAMPING, CP_FREQUENCY, KT_DAMPING, KT_FREQUENCY, LOWPASS_FREQUENCY, mavroeidis_papageorgiou,
                        sos_filter, synthetic_accelerogram, synthetic_filter)

__all__ = ["CP_DAMPING", "CP_FREQUENCY", "KT_DAMPING", "KT_FREQUENCY", "LOWPASS_FREQUENCY", "MAX_LINES",
           "NOISE_FILTER_ORDER", "RECORD_DT", "Excitation", "G", "GroundMotion", "SignalFileError",
           "band_limited_noise", "fade_in", "make_excitation", "mavroeidis_papageorgiou", "read_at2", "read_text",
           "resample", "scale_to_pga", "sine", "sos_filter", "synthetic_accelerogram", "synthetic_filter"]
