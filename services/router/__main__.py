"""The Zenoh router of the INS bus, as its own supervised process.

No ``zenohd`` binary is installable here; a zenoh-python session in router
mode is a complete router.  It listens on the bus endpoint, holds its own
liveliness token and publishes its status like every other service.
"""

import dataclasses

from shared.runtime import Service, load_service_config, service_args


def main():
    args = service_args("Zenoh router of the INS bus").parse_args()
    bus, _ = load_service_config(args, "router", None)
    service = Service("router", dataclasses.replace(bus, mode="router"))
    print(f"router listening on {bus.router}", flush=True)
    service.run()


if __name__ == "__main__":
    main()
