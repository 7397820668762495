"""The attitude service on the bus: ``python -m services.attitude --config FILE
--router EP --vid ID [--mode eskf|seed]`` (the generic shell, ``shared.shell``)."""

from __future__ import annotations

import dataclasses

from shared.shell import serve

from . import NAME, make_core
from .settings import AttitudeSettings


def _make_core(settings: AttitudeSettings, args):
    if args.mode:
        settings = dataclasses.replace(settings, mode=args.mode)
    return make_core(settings)


def main(argv=None):
    serve(NAME, "Attitude: quaternion ESKF (default) or the thesis's EKF", AttitudeSettings,
          _make_core, add_args=lambda p: p.add_argument(
              "--mode", choices=("eskf", "seed"), help="override [attitude] mode"), argv=argv)


if __name__ == "__main__":
    main()
