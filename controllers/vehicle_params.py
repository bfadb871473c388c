"""Vehicle parameters: Table 1 of the paper plus every value it leaves open.

One typed place, read from ``controllers/data/vehicle.toml`` (see the justification of each value
there). Cornering-stiffness convention: Table 1's C_f and C_r are per tyre; Eq. 7 uses 2*C per axle;
the simulator's nonlinear tyre has exactly these per-tyre stiffnesses at small slip and static load.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from controllers.plant_params import PlantParams

GRAVITY_MPS2 = 9.81
_DEG = math.pi / 180.0

PLAUSIBLE_RANGES: dict[str, tuple[float, float]] = {
    # Table 1: passenger cars and light vans
    "mass_kg": (400.0, 4000.0),
    "yaw_inertia_kgm2": (200.0, 10000.0),
    "cornering_stiffness_front_npr": (5e3, 3e5),
    "cornering_stiffness_rear_npr": (5e3, 3e5),
    "cog_to_front_m": (0.3, 3.0),
    "cog_to_rear_m": (0.3, 3.0),
    # steering: ratios of production racks 10-25; a lock of 1/4 to 2 turns each side; EPS rates up
    # to 1000 deg/s (the safety gate caps what it lets through lower still: vehicle_io.safety_gate)
    "steering_ratio": (8.0, 30.0),
    "max_steering_wheel_angle_rad": (1.5, 12.6),
    "max_steering_wheel_rate_radps": (0.5, 17.5),
    "column_inertia_kgm2": (1e-3, 1.0),
    "column_damping_nmspr": (0.0, 20.0),
    "pd_kp_nm_per_deg": (0.1, 1000.0),
    "pd_kd_nms_per_deg": (0.0, 1000.0),
    "trail_m": (0.0, 0.2),
    # body and powertrain
    "cog_height_m": (0.2, 2.0),
    "frontal_area_m2": (0.5, 10.0),
    "drag_coefficient": (0.1, 1.5),
    "air_density_kgpm3": (0.5, 1.5),
    "rolling_resistance": (0.0, 0.1),
    "front_drive_share": (0.0, 1.0),
    "front_brake_share": (0.0, 1.0),
    "powertrain_time_constant_s": (0.01, 5.0),
    "max_accel_mps2": (0.1, 10.0),
    "max_decel_mps2": (0.1, 15.0),
    # tyre: Pacejka C of lateral force 1.1-1.9, E <= 1, mu from ice to racing slicks
    "peak_cornering_stiffness_npr": (5e3, 1e6),
    "shape_c": (0.5, 3.0),
    "curvature_e": (-10.0, 1.0),
    "friction": (0.05, 2.0),
    # simulation
    "kinematic_blend_low_mps": (0.0, 10.0),
    "kinematic_blend_high_mps": (0.1, 20.0),
    "kinematic_relaxation_s": (1e-3, 1.0),
}
"""Physically plausible [low, high] per field of a vehicle TOML (inclusive): a value outside is a typo
or a unit mistake, refused with one line naming the key."""


@dataclass(frozen=True)
class VehicleParams:
    # Table 1
    mass_kg: float
    yaw_inertia_kgm2: float
    cornering_stiffness_front_npr: float
    cornering_stiffness_rear_npr: float
    cog_to_front_m: float
    cog_to_rear_m: float
    # steering (Eq. 6, Eq. 24, Eq. 25)
    steering_ratio: float
    max_steering_wheel_angle_rad: float
    max_steering_wheel_rate_radps: float
    column_inertia_kgm2: float
    column_damping_nmspr: float
    pd_kp_nm_per_deg: float
    pd_kd_nms_per_deg: float
    trail_m: float
    # body and powertrain
    cog_height_m: float
    frontal_area_m2: float
    drag_coefficient: float
    air_density_kgpm3: float
    rolling_resistance: float
    front_drive_share: float
    front_brake_share: float
    powertrain_time_constant_s: float
    max_accel_mps2: float
    max_decel_mps2: float
    # tyre (Pacejka magic formula, lateral)
    peak_cornering_stiffness_npr: float
    shape_c: float
    curvature_e: float
    friction: float
    # simulation
    kinematic_blend_low_mps: float
    kinematic_blend_high_mps: float
    kinematic_relaxation_s: float
    # real-car effects of the simulated plant ([plant.*], controllers.plant_params; ideal when built
    # directly, the shipped ones from a TOML)
    plant: PlantParams = field(default_factory=lambda: PlantParams.from_table(None).ideal())

    @property
    def wheelbase_m(self) -> float:
        """L = l_f + l_r."""
        return self.cog_to_front_m + self.cog_to_rear_m

    @property
    def pd_kp_nm_per_rad(self) -> float:
        return self.pd_kp_nm_per_deg / _DEG

    @property
    def pd_kd_nms_per_rad(self) -> float:
        return self.pd_kd_nms_per_deg / _DEG

    @property
    def max_road_wheel_angle_rad(self) -> float:
        return self.max_steering_wheel_angle_rad / self.steering_ratio

    def static_tyre_load_n(self) -> tuple[float, float]:
        """Static vertical load per tyre (front, rear) [N]."""
        w = self.mass_kg * GRAVITY_MPS2 / self.wheelbase_m / 2.0
        return w * self.cog_to_rear_m, w * self.cog_to_front_m

    def tyre_load_factor_n(self) -> tuple[float, float]:
        """Pacejka a4 (front, rear) [N] so that a3*sin(2*atan(Fz0/a4)) equals Table 1's C at static load.

        sin(2*atan(x)) = 2x/(1+x^2) = c/a3 has the small root x = (1 - sqrt(1 - r^2))/r, r = c/a3.
        """
        out = []
        for fz0, c in zip(
            self.static_tyre_load_n(),
            (self.cornering_stiffness_front_npr, self.cornering_stiffness_rear_npr),
            strict=True,
        ):
            r = c / self.peak_cornering_stiffness_npr
            if not 0.0 < r < 1.0:
                raise ValueError("Table 1 cornering stiffness must lie below the peak a3")
            x = (1.0 - math.sqrt(1.0 - r * r)) / r
            out.append(fz0 / x)
        return out[0], out[1]

    def with_(self, **changes: float) -> VehicleParams:
        values: dict[str, Any] = dict(changes)  # the numbers only (the plant: with_plant)
        return replace(self, **values)

    def ideal(self) -> VehicleParams:
        """This vehicle in the ideal plant (every ``[plant.*]`` effect off: ``--ideal``)."""
        return replace(self, plant=self.plant.ideal())

    def with_plant(self, plant: PlantParams) -> VehicleParams:
        return replace(self, plant=plant)

    @classmethod
    def from_toml(cls, path: str | Path | None = None) -> VehicleParams:
        """Read a vehicle TOML (sections are only for the reader; keys must match the fields; the
        ``[plant.*]`` sections are the plant's effects, controllers.plant_params)."""
        if path is None:
            text = resources.files("controllers").joinpath("data/vehicle.toml").read_text()
        else:
            text = Path(path).read_text()
        raw = tomllib.loads(text)
        plant = PlantParams.from_table(raw.pop("plant", None))
        flat: dict[str, float] = {}
        for section in raw.values():
            if not isinstance(section, dict):
                raise ValueError("vehicle TOML: every key must sit in a [section]")
            flat.update(section)
        return cls.from_mapping(flat, plant)

    @classmethod
    def from_mapping(cls, flat: Mapping[str, Any], plant: PlantParams | None = None) -> VehicleParams:
        """From one flat mapping of every field (a TOML's sections merged, a drive log's ``vehicle``
        metadata), each value checked as ``validate_vehicle`` does; the plant's effects are ``plant``,
        or else the mapping's ``plant`` table (a log's), missing ones the shipped vehicle's."""
        flat = dict(flat)
        table = flat.pop("plant", None)
        if plant is None:
            plant = PlantParams.from_table(table)
        names = {f.name for f in fields(cls)} - {"plant"}
        unknown = sorted(set(flat) - names)
        missing = sorted(names - set(flat))
        if unknown or missing:
            raise ValueError(f"vehicle TOML: unknown keys {unknown}, missing keys {missing}")
        values: dict[str, float] = {}
        for k, v in flat.items():
            try:
                values[k] = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"vehicle TOML: {k} must be a number, not {v!r}") from None
        validate_vehicle(values)
        return cls(**values, plant=plant)


def validate_vehicle(values: dict[str, float]) -> None:
    """ValueError (one line, naming the key and the value) unless every value is finite and plausible."""
    for key, v in values.items():
        lo, hi = PLAUSIBLE_RANGES[key]
        if not math.isfinite(v):
            raise ValueError(f"vehicle TOML: {key} = {v} is not a finite number")
        if not lo <= v <= hi:
            raise ValueError(f"vehicle TOML: {key} = {v:g} is outside the plausible range [{lo:g}, {hi:g}]")
    low, high = values["kinematic_blend_low_mps"], values["kinematic_blend_high_mps"]
    if not low < high:
        raise ValueError(f"vehicle TOML: kinematic_blend_low_mps = {low:g} must lie below "
                         f"kinematic_blend_high_mps = {high:g}")
    for axle in ("front", "rear"):
        c = values[f"cornering_stiffness_{axle}_npr"]
        if not c < values["peak_cornering_stiffness_npr"]:
            raise ValueError(f"vehicle TOML: cornering_stiffness_{axle}_npr = {c:g} must lie below "
                             f"peak_cornering_stiffness_npr = {values['peak_cornering_stiffness_npr']:g}")


def default_vehicle(ideal: bool = False) -> VehicleParams:
    """The shipped hatchback (Table 1 + controllers/data/vehicle.toml); ``ideal``: in the ideal plant."""
    v = VehicleParams.from_toml()
    return v.ideal() if ideal else v
