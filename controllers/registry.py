"""Setups by name and the factory that builds a controller from a setup."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path

from controllers.families import FAMILIES, PARAMS, check_params
from controllers.interface import Controller, Setup
from controllers.proportional import ProportionalController
from controllers.vehicle_params import VehicleParams

# kind -> constructor(setup, vehicle, n, dt_s): the baseline P and the five families of §4
Factory = Callable[[Setup, VehicleParams, int, float], Controller]
_FACTORIES: dict[str, Factory] = {
    "p": lambda setup, vehicle, n, dt: ProportionalController(setup, n),
    **FAMILIES,
}


def register(kind: str, factory: Factory) -> None:
    _FACTORIES[kind] = factory


def _parse_setups(raw: dict) -> dict[str, Setup]:
    out: dict[str, Setup] = {}
    for name, table in raw.items():
        if not isinstance(table, dict) or "kind" not in table:
            raise ValueError(f"setup {name!r}: needs a 'kind'")
        extra = set(table) - {"kind", "preview_distance_m", "preview_time_s", "params"}
        if extra:
            raise ValueError(f"setup {name!r}: unknown keys {sorted(extra)}")
        params = table.get("params", {})
        if not isinstance(params, dict):
            raise ValueError(f"setup {name!r}: params must be a table")
        try:
            preview_distance_m = float(table.get("preview_distance_m", 0.0))
            preview_time_s = float(table.get("preview_time_s", 0.0))
        except (TypeError, ValueError):
            raise ValueError(f"setup {name!r}: preview_distance_m and preview_time_s must be numbers") from None
        setup = Setup(
            name=name,
            kind=str(table["kind"]),
            params=dict(params),
            preview_distance_m=preview_distance_m,
            preview_time_s=preview_time_s,
        )
        if setup.kind in PARAMS:  # a bad gain fails when the file is read, not when a run starts
            check_params(setup)
        out[name] = setup
    return out


def load_setups(path: str | Path | None = None) -> dict[str, Setup]:
    """All setups of a presets TOML (default: the shipped presets, Table 3 among them)."""
    if path is None:
        text = resources.files("controllers").joinpath("data/presets.toml").read_text()
    else:
        text = Path(path).read_text()
    return _parse_setups(tomllib.loads(text))


def get_setup(name: str, extra_paths: tuple[Path, ...] = ()) -> Setup:
    setups = load_setups()
    for p in extra_paths:
        setups.update(load_setups(p))
    try:
        return setups[name]
    except KeyError:
        raise KeyError(f"unknown controller setup {name!r}; known: {', '.join(sorted(setups))}") from None


def make_controller(setup: Setup, vehicle: VehicleParams, n: int = 1, dt_s: float = 0.05) -> Controller:
    try:
        factory = _FACTORIES[setup.kind]
    except KeyError:
        raise ValueError(f"setup {setup.name!r}: unknown controller kind {setup.kind!r}") from None
    return factory(setup, vehicle, n, dt_s)

