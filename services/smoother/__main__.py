"""The GPS-aided smoother navigator on the bus: ``python -m services.smoother [--standby]
--config F --router EP --vid ID`` (the generic shell with the navigator handover).

Started active, the origin is the configured one or the first good fix.
With ``--standby`` it listens silently, adopts the active navigator's origin
as soon as it hears it (so ``pos_ned`` stays continuous), initialises on
the next good fix and claims ``nav`` (``shared.navigator``).  The core's
counters ride along in ``status/smoother`` (field ``counters``).
"""

from __future__ import annotations

from shared.shell import serve_navigator

from . import NAME, make_core
from .settings import SmootherSettings


def main(argv=None):
    serve_navigator(NAME, "GPS-aided smoother navigator (source smoother)", SmootherSettings,
                    make_core, argv=argv)


if __name__ == "__main__":
    main()
