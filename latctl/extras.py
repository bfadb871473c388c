"""Optional dependencies: which extra of ``pip install latctl[...]`` brings a missing module.

The core install is what a car computer needs (drive, sim, demo, simulate, soak, log tools); the
evaluation bench and figures are extras (pyproject.toml). A command that reaches a missing one ends
with one line naming the extra, not a traceback.
"""

from __future__ import annotations

# top-level module -> extra that installs it (matplotlib is in both plot and bench: plot is the smaller)
EXTRA_OF_MODULE = {"pymoo": "bench", "dask": "bench", "distributed": "bench", "tqdm": "bench", "matplotlib": "plot",
                   "foxglove": "live"}


def missing_extra(exc: ImportError) -> str | None:
    """The one-line advice for an import of an optional dependency that failed, else None."""
    name = (getattr(exc, "name", None) or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(name)
    if extra is None:
        return None
    also = " (or latctl[bench])" if extra == "plot" else ""
    return f"needs {name}, from the optional '{extra}' extra: pip install 'latctl[{extra}]'{also}"
