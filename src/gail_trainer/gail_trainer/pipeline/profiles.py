"""Training profiles: named sections of a YAML file, with ``key=value`` overrides, strictly typed.

Every profile of a file must have the keys of its ``default`` profile; an unknown key (in the file
or an override) or a value of the wrong type is a :class:`ConfigError` naming the file and key.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import yaml

from acrl_sim.world import ConfigError, read_yaml


def config_dir() -> Path:
    here = Path(__file__).resolve().parents[2] / "config"
    if here.is_dir():
        return here
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("gail_trainer")) / "config"


def _coerce(value: Any, like: Any, where: str) -> Any:
    if isinstance(like, bool):
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
    elif isinstance(like, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif isinstance(like, float):
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif isinstance(like, list):
        if isinstance(value, list):
            return value
    elif isinstance(like, str) and isinstance(value, str):
        return value
    raise ConfigError(f"{where}: expected {type(like).__name__}, got {value!r}")


def load_profile(
    path: str | Path, name: str = "default", overrides: list[str] | None = None
) -> dict[str, Any]:
    """Profile ``name`` of ``path`` with ``overrides`` (``key=value``, value parsed as YAML)."""
    p = Path(path)
    data = read_yaml(p, "profiles")
    if not isinstance(data, dict) or "default" not in data:
        raise ConfigError(f"{p}: expected profiles (a mapping with a 'default' profile)")
    if name not in data:
        raise ConfigError(f"{p}: no profile {name!r} (have: {', '.join(data)})")
    reference = data["default"]
    out = dict(reference)
    for key, value in (data[name] or {}).items():
        if key not in reference:
            raise ConfigError(f"{p}: profile {name}: unknown key {key!r}")
        out[key] = _coerce(value, reference[key], f"{p}: {name}.{key}")
    for item in overrides or []:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ConfigError(f"--set {item!r}: expected key=value")
        if key not in reference:
            raise ConfigError(f"--set {key}: unknown key (known: {', '.join(reference)})")
        out[key] = _coerce(yaml.safe_load(raw), reference[key], f"--set {key}")
    return out


def content_hash(*parts: Any) -> str:
    """A short stable hash of plain data (configs), for provenance and resumable stages."""
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
