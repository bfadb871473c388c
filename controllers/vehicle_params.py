"""Vehicle parameters: Table 1 of the paper plus every value it leaves open.

One typed place, read from ``controllers/data/vehicle.toml`` (see the justification of each value
there). Cornering-stiffness convention: Table 1's C_f and C_r are per tyre; Eq. 7 uses 2*C per axle;
the simulator's nonlinear tyre has exactly these per-tyre stiffnesses at small slip and static load.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path

GRAVITY_MPS2 = 9.81
_DEG = math.pi / 180.0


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
        return replace(self, **changes)

    @classmethod
    def from_toml(cls, path: str | Path | None = None) -> VehicleParams:
        """Read a vehicle TOML (sections are only for the reader; keys must match the fields)."""
        if path is None:
            text = resources.files("controllers").joinpath("data/vehicle.toml").read_text()
        else:
            text = Path(path).read_text()
        raw = tomllib.loads(text)
        flat: dict[str, float] = {}
        for section in raw.values():
            if not isinstance(section, dict):
                raise ValueError("vehicle TOML: every key must sit in a [section]")
            flat.update(section)
        names = {f.name for f in fields(cls)}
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
        return cls(**values)


def default_vehicle() -> VehicleParams:
    """The shipped hatchback (Table 1 + controllers/data/vehicle.toml)."""
    return VehicleParams.from_toml()
