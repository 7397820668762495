"""The GPS-aided smoother navigator on the bus: ``python -m services.smoother [--standby]
--config F --router EP --vid ID`` (the generic shell with the navigator handover).

Started active, the origin is the configured one or the first good fix.
With ``--standby`` it listens silently, adopts the active navigator's origin
as soon as it hears it (so ``pos_ned`` stays continuous), initialises on
the next good fix and claims ``nav`` (``shared.navigator``).  The core's
counters ride along in ``status/smoother`` (field ``counters``).
"""

from __future__ import annotations

from shared.navigator import Handover
from shared.shell import CoreShell, serve

from . import NAME, make_core
from .settings import SmootherSettings


def main(argv=None):
    serve(NAME, "GPS-aided smoother navigator (source smoother)", SmootherSettings,
          lambda settings, args: make_core(settings),
          add_args=lambda p: p.add_argument(
              "--standby", action="store_true",
              help="start silent, adopt the active navigator's origin, take over when ready"),
          wire=lambda service, core, config, args: CoreShell(
              service, core, config, Handover(core, args.standby, config.navigator)),
          argv=argv)


if __name__ == "__main__":
    main()
