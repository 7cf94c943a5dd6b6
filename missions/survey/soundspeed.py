"""Speed of sound in fresh water, and rescaling a sounder's depth to it.

A single-beam sounder turns the two-way travel time of its ping into a range with
a sound speed it assumes (1500 m/s on most units, the speed in sea water). Fresh
water is slower: about 1439 m/s at 8 °C, so a sounder set to 1500 m/s reads 4 %
deep. The true range is ``raw * c_true / c_assumed`` (the travel time is what was
measured; only the speed it was multiplied by changes).

The equation is Marczak's (1997) fit to pure water at atmospheric pressure,

    c(T) = 1402.385 + 5.038813 T - 5.799136e-2 T^2 + 3.287156e-4 T^3
           - 1.398845e-6 T^4 + 2.787860e-9 T^5          [m/s, T in °C]

valid for 0-95 °C (W. Marczak, "Water as a standard in the measurements of speed
of sound in liquids", J. Acoust. Soc. Am. 102 (5), 1997, 2776-2779). River water's
few hundred mg/l of dissolved solids change it by well under 0.1 m/s per 100 mg/l,
and the pressure of a few metres of water by ~0.1 m/s: both far below what a
single-beam survey resolves, and folded into the sound-speed uncertainty instead.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import numpy.typing as npt

#: The temperature range over which Marczak's fit holds, °C.
VALID_RANGE_C = (0.0, 95.0)

_COEFFS = (1402.385, 5.038813, -5.799136e-2, 3.287156e-4, -1.398845e-6, 2.787860e-9)

FloatOrArray = TypeVar("FloatOrArray", float, npt.NDArray[np.float64])


def fresh_water_sound_speed(temperature_c: FloatOrArray) -> FloatOrArray:
    """Speed of sound in pure water at atmospheric pressure, m/s (Marczak 1997).

    Raises ``ValueError`` naming the value for a temperature outside 0-95 °C or
    not finite: outside its range the fit is an extrapolation, not a measurement.
    """
    t = np.asarray(temperature_c, dtype=np.float64)
    lo, hi = VALID_RANGE_C
    bad = ~np.isfinite(t) | (t < lo) | (t > hi)
    if np.any(bad):
        first = float(t[bad].flat[0]) if t.ndim else float(t)
        raise ValueError(
            f"water temperature {first} °C is outside Marczak's 0-95 °C range"
        )
    c = np.zeros_like(t)
    for k in reversed(_COEFFS):  # Horner
        c = c * t + k
    if isinstance(temperature_c, np.ndarray):
        return c
    return float(c)


def rescale_range(
    raw_m: FloatOrArray, assumed_mps: float, true_mps: FloatOrArray
) -> FloatOrArray:
    """The range a sounder set to ``assumed_mps`` would have read at ``true_mps``.

    ``raw_m`` is what the sounder reported (below the transducer); the result is
    ``raw_m * true_mps / assumed_mps``.
    """
    if not (np.isfinite(assumed_mps) and 1300.0 <= assumed_mps <= 1700.0):
        raise ValueError(f"assumed sound speed {assumed_mps} m/s: expected 1300-1700 m/s")
    out = np.asarray(raw_m, dtype=np.float64) * np.asarray(true_mps, dtype=np.float64) / assumed_mps
    if isinstance(raw_m, np.ndarray) or isinstance(true_mps, np.ndarray):
        return out
    return float(out)
