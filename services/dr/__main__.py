"""The dead-reckoning navigator on the bus: ``python -m services.dr [--standby] --config F
--router EP --vid ID`` (the generic shell with the navigator handover).

With ``--standby`` it starts silent; once it hears the active navigator
(its origin and latest nav) it continues from them and claims ``nav``, so
``deploy/swap nav dr`` leaves no jump and no gap; hearing no other it starts
on its own (``shared.navigator``).
"""

from __future__ import annotations

from shared.navigator import Handover
from shared.shell import CoreShell, serve

from . import NAME, make_core
from .settings import DrSettings


def main(argv=None):
    serve(NAME, "Dead-reckoning navigator (source dr)", DrSettings,
          lambda settings, args: make_core(settings),
          add_args=lambda p: p.add_argument(
              "--standby", action="store_true",
              help="start silent; take over nav from the active navigator when ready"),
          wire=lambda service, core, config, args: CoreShell(
              service, core, config, Handover(core, args.standby, config.navigator)),
          argv=argv)


if __name__ == "__main__":
    main()
