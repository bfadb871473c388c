"""The upstream Foxglove JSON schemas, from the ``@foxglove/schemas`` npm package (not a copy of ours).

The PyPI package ``foxglove-sdk`` (0.30) ships its message schemas only as protobuf descriptors
(``foxglove.messages.Log.get_schema().encoding == "protobuf"``); the JSON schemas Foxglove
generates are published in the npm package ``@foxglove/schemas`` as ``dist/jsonschema/index.js``,
one ``exports.<Name> = {...};`` JSON object per schema. Where the package is looked for, in order:

1. ``$FOXGLOVE_SCHEMAS``: an unpacked package directory or its ``.tgz``;
2. ``node_modules/@foxglove/schemas`` in the checkout (``npm install @foxglove/schemas``);
3. a cache (``~/.cache/latctl/``) filled once by ``npm pack @foxglove/schemas@VERSION`` when npm is
   on the PATH.

:func:`upstream_schemas` returns None with the reason when none of these works (tests skip).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tarfile
from pathlib import Path

VERSION = "2.1.0"
ROOT = Path(__file__).resolve().parents[2]
_EXPORT = re.compile(r"^exports\.(\w+) = (\{.*?^\});$", re.M | re.S)
HOW = (f"needs the @foxglove/schemas npm package: `npm pack @foxglove/schemas@{VERSION}` and set "
       "FOXGLOVE_SCHEMAS to the .tgz (or npm on the PATH, or node_modules/@foxglove/schemas)")


def _unpacked(tgz: Path, dest: Path) -> Path:
    if not (dest / "package").is_dir():
        dest.mkdir(parents=True, exist_ok=True)
        with tarfile.open(tgz) as tf:
            tf.extractall(dest, filter="data")
    return dest / "package"


def _package_dir() -> tuple[Path | None, str]:
    env = os.environ.get("FOXGLOVE_SCHEMAS")
    if env:
        p = Path(env)
        if p.is_file():
            return _unpacked(p, Path.home() / ".cache" / "latctl" / f"foxglove-schemas-{p.stem}"), ""
        return (p, "") if p.is_dir() else (None, f"FOXGLOVE_SCHEMAS={env} does not exist")
    local = ROOT / "node_modules" / "@foxglove" / "schemas"
    if local.is_dir():
        return local, ""
    cache = Path.home() / ".cache" / "latctl" / f"foxglove-schemas-{VERSION}"
    if (cache / "package").is_dir():
        return cache / "package", ""
    npm = shutil.which("npm")
    if npm is None:
        return None, HOW
    cache.mkdir(parents=True, exist_ok=True)
    try:
        out = subprocess.run([npm, "pack", f"@foxglove/schemas@{VERSION}", "--pack-destination", str(cache)],
                             capture_output=True, text=True, timeout=180)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, f"npm pack @foxglove/schemas failed ({exc}); {HOW}"
    tgz = sorted(cache.glob("foxglove-schemas-*.tgz"))
    if out.returncode != 0 or not tgz:
        return None, f"npm pack @foxglove/schemas failed: {out.stderr.strip()[-200:]}; {HOW}"
    return _unpacked(tgz[-1], cache), ""


def upstream_schemas() -> tuple[dict[str, dict] | None, str]:
    """({'foxglove.Log': schema, ...}, '') or (None, why not)."""
    pkg, why = _package_dir()
    if pkg is None:
        return None, why
    index = pkg / "dist" / "jsonschema" / "index.js"
    if not index.is_file():
        return None, f"{index} missing; {HOW}"
    schemas = {}
    for _name, body in _EXPORT.findall(index.read_text()):
        schema = json.loads(body)
        schemas[schema["title"]] = schema
    if not schemas:
        return None, f"no schemas parsed from {index}"
    return schemas, ""
