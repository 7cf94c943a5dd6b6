"""Fresh-water sound speed (Marczak 1997) against published values, and the range rescale."""

from __future__ import annotations

import numpy as np
import pytest

from missions.survey.soundspeed import fresh_water_sound_speed, rescale_range


@pytest.mark.parametrize(
    ("t_c", "c_mps"),
    # Pure water at 1 atm, as tabulated by Del Grosso & Mader (1972) / Bilaniuk & Wong (1993):
    # Marczak's fit agrees with them within 0.05 m/s over 0-40 °C.
    [(0.0, 1402.39), (10.0, 1447.27), (20.0, 1482.35), (30.0, 1509.14), (40.0, 1528.88)],
)
def test_marczak_matches_the_tables(t_c: float, c_mps: float) -> None:
    assert fresh_water_sound_speed(t_c) == pytest.approx(c_mps, abs=0.1)


def test_a_1500_sounder_in_8_degree_water_reads_four_percent_deep() -> None:
    c = fresh_water_sound_speed(8.0)
    assert 1438.0 < c < 1441.0
    # 10.00 m reported at 1500 m/s is 9.59 m at the true speed.
    assert rescale_range(10.0, 1500.0, c) == pytest.approx(10.0 * c / 1500.0)
    assert rescale_range(10.0, 1500.0, c) == pytest.approx(9.594, abs=0.002)


def test_arrays_in_arrays_out() -> None:
    t = np.array([4.0, 8.0, 12.0])
    c = fresh_water_sound_speed(t)
    assert isinstance(c, np.ndarray) and c.shape == (3,)
    assert np.all(np.diff(c) > 0)
    out = rescale_range(np.array([1.0, 2.0, 3.0]), 1500.0, c)
    assert np.allclose(out, np.array([1.0, 2.0, 3.0]) * c / 1500.0)


@pytest.mark.parametrize("bad", [-1.0, 96.0, float("nan"), float("inf")])
def test_outside_the_fit_is_refused_with_the_value(bad: float) -> None:
    with pytest.raises(ValueError, match="outside Marczak"):
        fresh_water_sound_speed(bad)


def test_an_absurd_assumed_speed_is_refused() -> None:
    with pytest.raises(ValueError, match="assumed sound speed 15.0"):
        rescale_range(10.0, 15.0, 1440.0)
