"""The dead-reckoning navigator on the bus: ``python -m services.dr [--standby] --config F
--router EP --vid ID`` (the generic shell with the navigator handover).

With ``--standby`` it starts silent; once it hears the active navigator
(its origin and latest nav) it continues from them and claims ``nav``, so
``deploy/swap nav dr`` leaves no jump and no gap; hearing no other it starts
on its own (``shared.navigator``).
"""

from __future__ import annotations

from shared.shell import serve_navigator

from . import NAME, make_core
from .settings import DrSettings


def main(argv=None):
    serve_navigator(NAME, "Dead-reckoning navigator (source dr)", DrSettings, make_core,
                    argv=argv)


if __name__ == "__main__":
    main()
