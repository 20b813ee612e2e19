import pytest

from pliant.control.battery import (
    flight_time_min,
    hover_power_W,
    mass_exponent,
    remaining_time_s,
    state_of_charge,
    usable_energy_Wh,
)
from pliant.control.errors import InvalidInputError
from pliant.control.params import default_params

B = default_params().battery


def test_battery_passes_through_the_paper_points():
    assert flight_time_min(1.7, B) == pytest.approx(18.0)
    assert flight_time_min(2.5, B) == pytest.approx(7.0)
    assert mass_exponent(B) == pytest.approx(2.449, abs=1e-3)


def test_battery_heavier_flies_shorter():
    assert flight_time_min(1.7, B) > flight_time_min(2.0, B) > flight_time_min(2.5, B)


def test_battery_remaining_time_from_energy_used():
    full = remaining_time_s(0.0, 2.0, B)
    assert full == pytest.approx(flight_time_min(2.0, B) * 60.0)
    half = remaining_time_s(usable_energy_Wh(B) / 2, 2.0, B)
    assert half == pytest.approx(full / 2)
    assert remaining_time_s(1e6, 2.0, B) == 0.0
    assert state_of_charge(usable_energy_Wh(B) / 4, B) == pytest.approx(0.75)
    assert hover_power_W(2.0, B) > hover_power_W(1.7, B)


def test_battery_rejects_bad_input():
    with pytest.raises(InvalidInputError):
        flight_time_min(0.0, B)
    with pytest.raises(InvalidInputError):
        remaining_time_s(-1.0, 2.0, B)
