"""The latctl CAN contract (latctl.dbc, described in README.md), installed as package data so that an
installed latctl finds the same file as the checkout: ``dbc/latctl.dbc`` stays the contract's home."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def contract_path() -> Path:
    """Path of latctl.dbc: the checkout's ``dbc/latctl.dbc``, or the copy a wheel installed."""
    # A wheel installs unpacked, so the resource is a real file; Path() makes it one cantools can open.
    return Path(str(resources.files(__name__).joinpath("latctl.dbc")))


def port_path(name: str) -> Path:
    """Path of the shipped port file ``name`` (dbc/ports/NAME.toml; vehicle_io.port reads it)."""
    return Path(str(resources.files(__name__).joinpath("ports", f"{name}.toml")))
