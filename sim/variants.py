"""Vehicle parameter variations of the Monte Carlo robustness test (§5.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.vehicle_params import VehicleParams
from sim.vehicle import VehicleVariants


@dataclass(frozen=True)
class VariationSpec:
    """§5.3: mass ~ N(1372, 137.2) kg, I_z ~ N(1990, 199) kg m^2, mu ~ U(0.5, 1.17), a3 ~ N(80157, 16031) N/rad."""

    mass_mean_kg: float = 1372.0
    mass_sigma_kg: float = 137.2
    yaw_inertia_mean_kgm2: float = 1990.0
    yaw_inertia_sigma_kgm2: float = 199.0
    friction_low: float = 0.5
    friction_high: float = 1.17
    a3_mean_npr: float = 80157.0
    a3_sigma_npr: float = 16031.0


def sample_variants(n: int, seed: int | None = 0, spec: VariationSpec = VariationSpec()) -> VehicleVariants:
    """Draw n vehicles. The tyre's load factors a4 stay those of the nominal tyre, so a draw scales
    every cornering stiffness by a3/80157. a3 is floored at 20 % of its mean (a -4-sigma tail) to keep
    the tyre physical."""
    rng = np.random.default_rng(seed)
    return VehicleVariants(
        mass_kg=rng.normal(spec.mass_mean_kg, spec.mass_sigma_kg, n),
        yaw_inertia_kgm2=rng.normal(spec.yaw_inertia_mean_kgm2, spec.yaw_inertia_sigma_kgm2, n),
        friction=rng.uniform(spec.friction_low, spec.friction_high, n),
        peak_cornering_stiffness_npr=np.maximum(rng.normal(spec.a3_mean_npr, spec.a3_sigma_npr, n),
                                                0.2 * spec.a3_mean_npr),
    )


def variants_for(params: VehicleParams, n: int, seed: int | None) -> VehicleVariants:
    """n = 1: the nominal vehicle; n > 1: n Monte Carlo draws (§5.3)."""
    return VehicleVariants.nominal(params, 1) if n == 1 else sample_variants(n, seed)
