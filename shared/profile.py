"""Deployment profiles (``deploy/profiles/NAME.toml``) and the settings they give each service.

A profile names the services ``deploy/up`` starts and configures each in its
own table; ``[bus]``, ``[schedule]`` and ``[limits]`` are shared by all.
``deploy/deploy.py`` writes the profile (plus command-line choices) as the
config every service reads; benchmarks, tests and ``ins replay --offline``
read the same profile through ``deployed`` so that what they measure is
what users run.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path

from shared.config import section
from shared.limits import Limits
from shared.navigator import NavigatorSettings
from shared.runtime import BusSettings
from shared.schedule import ScheduleSettings

PROFILES = Path(__file__).resolve().parents[1] / "deploy" / "profiles"
DEFAULT_PROFILE = "default"


class ProfileError(ValueError):
    pass


def load_profile(name: str) -> dict:
    """A profile by name (``deploy/profiles/NAME.toml``) or by path to a ``.toml`` file."""
    path = Path(name) if name.endswith(".toml") else PROFILES / f"{name}.toml"
    if not path.is_file():
        names = ", ".join(sorted(p.stem for p in PROFILES.glob("*.toml")))
        raise ProfileError(f"no profile {name!r} (profiles: {names})")
    with open(path, "rb") as f:
        return tomllib.load(f)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ProfileError(f"cannot write {v!r} to TOML")


def dump_toml(doc: dict) -> str:
    """TOML text of a document of tables of scalars, arrays and nested tables."""
    out = []

    def table(prefix: str, tbl: dict):
        scalars = {k: v for k, v in tbl.items() if not isinstance(v, dict)}
        out.append(f"[{prefix}]")
        out.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
        out.append("")
        for k, v in tbl.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}", v)

    for name, tbl in doc.items():
        table(name, tbl)
    return "\n".join(out)


def config_doc(profile: dict) -> dict:
    """The config the services of ``profile`` read: every table but ``[profile]`` and
    ``[security]`` (deploy's: credentials, ACL, HMI operators)."""
    return {k: dict(v) for k, v in profile.items() if k not in ("profile", "security")}


@dataclass(frozen=True)
class ServiceConfig:
    """Everything a service reads from its config: ``[bus]``, its own table,
    and the tables every estimator shares (``[schedule]``, ``[limits]``,
    ``[navigator]``)."""

    bus: BusSettings
    settings: object
    schedule: ScheduleSettings
    limits: Limits
    navigator: NavigatorSettings


def service_config(doc: dict, name: str, settings_cls, bus_overrides: dict | None = None
                   ) -> ServiceConfig:
    """The config of service ``name`` from a config document."""
    bus_table = dict(doc.get("bus", {})) | (bus_overrides or {})
    return ServiceConfig(
        bus=section({"bus": bus_table}, "bus", BusSettings),
        settings=section(doc, name, settings_cls) if settings_cls is not None else None,
        schedule=section(doc, "schedule", ScheduleSettings),
        limits=section(doc, "limits", Limits),
        navigator=section(doc, "navigator", NavigatorSettings))


def deployed(name: str, settings_cls, profile: str = DEFAULT_PROFILE,
             **overrides) -> ServiceConfig:
    """Service ``name``'s config in ``profile``, its own table updated with ``overrides``
    (a benchmark that needs other settings names them here, and says why)."""
    doc = config_doc(load_profile(profile))
    doc.setdefault(name, {}).update(overrides)
    return service_config(doc, name, settings_cls)
