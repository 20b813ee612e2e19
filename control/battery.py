"""Battery model: hover flight time against take-off mass, and remaining time from energy used.

The paper gives two points: 18 min at 1.7 kg and 7 min at 2.5 kg on a 4S 5000 mAh pack. Momentum
theory alone (hover power ~ m^1.5) cannot pass through both (it predicts 10.1 min at 2.5 kg), because
propeller efficiency falls and the pack sags at high current. The model here is the power law through
both points::

    t(m) = t_a (m / m_a)^-n,   n = ln(t_a / t_b) / ln(m_b / m_a)   (n = 2.45 with the paper's points)

and the hover power that drains the usable energy in that time, ``P(m) = E_usable / t(m)``.
"""

from __future__ import annotations

import math

from pliant.control._check import finite, positive
from pliant.control.errors import InvalidInputError
from pliant.control.params import BatteryParams


def mass_exponent(b: BatteryParams) -> float:
    """The exponent n of ``t ~ m^-n`` through the two points."""
    return math.log(b.time_a_min / b.time_b_min) / math.log(b.mass_b_kg / b.mass_a_kg)


def flight_time_min(mass_kg: float, battery: BatteryParams) -> float:
    """Hover flight time (min) of a full pack at take-off mass ``mass_kg``."""
    m = positive(mass_kg, "mass_kg")
    return battery.time_a_min * (m / battery.mass_a_kg) ** (-mass_exponent(battery))


def usable_energy_Wh(battery: BatteryParams) -> float:
    return battery.energy_Wh * battery.usable_fraction


def hover_power_W(mass_kg: float, battery: BatteryParams) -> float:
    """Electrical power (W) of hover at ``mass_kg``: the usable energy over the flight time."""
    return usable_energy_Wh(battery) * 60.0 / flight_time_min(mass_kg, battery)


def power_W(mass_kg: float, thrust_N: float, gravity: float, battery: BatteryParams) -> float:
    """Electrical power at total thrust ``thrust_N``: hover power scaled by (T / m g)^1.5 (momentum
    theory for a change of thrust at fixed disc area)."""
    m = positive(mass_kg, "mass_kg")
    t = max(finite(thrust_N, "thrust_N"), 0.0)
    return hover_power_W(m, battery) * (t / (m * gravity)) ** 1.5


def remaining_time_s(
    energy_used_Wh: float, mass_kg: float, battery: BatteryParams, power: float | None = None
) -> float:
    """Time left (s) at ``power`` W (default the hover power at ``mass_kg``) after ``energy_used_Wh``."""
    used = finite(energy_used_Wh, "energy_used_Wh")
    if used < 0.0:
        raise InvalidInputError("energy_used_Wh must be >= 0")
    p = hover_power_W(mass_kg, battery) if power is None else positive(power, "power")
    return max(usable_energy_Wh(battery) - used, 0.0) / p * 3600.0


def state_of_charge(energy_used_Wh: float, battery: BatteryParams) -> float:
    """Fraction of the usable energy left, in [0, 1]."""
    return min(max(1.0 - energy_used_Wh / usable_energy_Wh(battery), 0.0), 1.0)
