"""Unit names a DBC may give a signal, and their factor to the stack's SI unit.

A port file (vehicle_io.port) states the unit of every signal it binds; the name must be the DBC's
own (checked), and the factor from that unit to the stack's comes from this table, never from the
port file: a port cannot scale a km/h signal as if it were m/s. Where a DBC leaves a signal without
a unit (opendbc's Toyota files), the port gives it (``unit_as``) and ``port check`` says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Unit:
    quantity: str
    """What it measures: angle, angular_rate, speed, acceleration, torque, none (a state or count)."""
    to_si: float
    """Factor from this unit to the stack's (rad, rad/s, m/s, m/s^2, N m)."""


_DEG = math.pi / 180.0
_G_MPS2 = 9.80665  # standard gravity (ISO 80000-3)
UNITS: dict[str, Unit] = {
    # the stack's own (dbc/latctl.dbc)
    "rad": Unit("angle", 1.0), "rad/s": Unit("angular_rate", 1.0), "m/s": Unit("speed", 1.0),
    "m/s^2": Unit("acceleration", 1.0), "N m": Unit("torque", 1.0), "": Unit("none", 1.0),
    # common DBC spellings
    "deg": Unit("angle", _DEG), "deg/s": Unit("angular_rate", _DEG), "km/h": Unit("speed", 1.0 / 3.6),
    "kph": Unit("speed", 1.0 / 3.6), "g": Unit("acceleration", _G_MPS2), "Nm": Unit("torque", 1.0),
    # Volkswagen's unit identifiers (opendbc vw_*.dbc)
    "Unit_DegreOfArc": Unit("angle", _DEG), "Unit_DegreOfArcPerSecon": Unit("angular_rate", _DEG),
    "Unit_KiloMeterPerHour": Unit("speed", 1.0 / 3.6), "Unit_MeterPerSeconSquar": Unit("acceleration", 1.0),
    "Unit_ForceOfGravi": Unit("acceleration", _G_MPS2), "Unit_NewtoMeter": Unit("torque", 1.0),
    "Unit_centiNewtoMeter": Unit("torque", 0.01),
}


def unit(name: str) -> Unit:
    """The unit called ``name`` (ValueError naming the known ones if it is not in the table)."""
    try:
        return UNITS[name]
    except KeyError:
        raise ValueError(f"unknown unit {name!r} (known: {', '.join(repr(k) for k in UNITS)})") from None
