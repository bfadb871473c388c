"""Setups by name (presets TOML files) and the factory that builds a controller from a setup."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from controllers.families import FAMILIES
from controllers.interface import Controller, Setup
from controllers.sampling import CONTROL_PERIOD_S
from controllers.vehicle_params import VehicleParams

SHIPPED_PRESETS = "controllers/data/presets.toml"
"""How errors name the shipped presets file."""
_SETUP_KEYS = ("kind", "preview_distance_m", "preview_time_s", "params")


def _parse_setup(name: str, table: object) -> Setup:
    if not isinstance(table, dict) or "kind" not in table:
        raise ValueError(f"setup {name!r}: needs a 'kind'")
    extra = sorted(set(table) - set(_SETUP_KEYS))
    if extra:
        raise ValueError(f"setup {name!r}: unknown keys {extra} (a setup has {', '.join(_SETUP_KEYS)})")
    if not isinstance(table["kind"], str):
        raise ValueError(f"setup {name!r}: kind must be a string (got {table['kind']!r})")
    return Setup(name=name, kind=table["kind"], params=table.get("params", {}),
                 preview_distance_m=table.get("preview_distance_m", 0.0),
                 preview_time_s=table.get("preview_time_s", 0.0))


def parse_setups(text: str, source: str) -> dict[str, Setup]:
    """Every setup of a presets TOML text, each checked (controllers.family_params); a one-line
    ValueError ``SOURCE: setup NAME: FIELD ...`` for the first thing wrong."""
    try:
        raw = tomllib.loads(text)
        return {name: _parse_setup(name, table) for name, table in raw.items()}
    except ValueError as exc:  # tomllib.TOMLDecodeError is one
        raise ValueError(f"{source}: {exc}") from None


def load_setups(path: str | Path | None = None) -> dict[str, Setup]:
    """All setups of a presets TOML (default: the shipped presets, Table 3 among them)."""
    if path is None:
        return parse_setups(resources.files("controllers").joinpath("data/presets.toml").read_text(), SHIPPED_PRESETS)
    return parse_setups(Path(path).read_text(), str(path))


def get_setup(name: str, extra_paths: tuple[Path, ...] = ()) -> Setup:
    setups = load_setups()
    for p in extra_paths:
        setups.update(load_setups(p))
    try:
        return setups[name]
    except KeyError:
        raise KeyError(f"unknown controller setup {name!r}; known: {', '.join(sorted(setups))}") from None


def make_controller(setup: Setup, vehicle: VehicleParams, n: int = 1, dt_s: float = CONTROL_PERIOD_S) -> Controller:
    """The controller of a (checked) setup for ``n`` vehicles, discretised for ``dt_s``."""
    return FAMILIES[setup.kind](setup, vehicle, n, dt_s)
