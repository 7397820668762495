"""The INS services, one package each (``python -m services.NAME``).

A vehicle install has the base dependencies only (pyproject's
``dependencies``); a service that needs more names its pyproject extra here,
``deploy/setup PROFILE`` installs the extras of the profile's services, and
``require`` (called by the service package on import) fails with the extra's
name when it is missing.
"""

from __future__ import annotations

import importlib.util

EXTRAS: dict[str, tuple[str, tuple[str, ...]]] = {
    # service: (pyproject extra, the modules it brings)
    "smoother": ("smoother", ("gtsam",)),
    "hmi": ("hmi", ("aiohttp", "plotly")),
    "mavlink": ("mavlink", ("pymavlink",)),
}


def missing(service: str) -> list[str]:
    """The modules of ``service``'s extra that are not installed."""
    _, modules = EXTRAS.get(service, ("", ()))
    return [m for m in modules if importlib.util.find_spec(m) is None]


def require(service: str):
    """Raise ImportError naming the extra when ``service`` lacks a module of it."""
    gone = missing(service)
    if gone:
        extra = EXTRAS[service][0]
        raise ImportError(
            f"services.{service} needs the '{extra}' extra ({', '.join(gone)} not installed): "
            f"deploy/setup installs it (or: pip install -e '.[{extra}]')")
