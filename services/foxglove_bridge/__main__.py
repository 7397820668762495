"""Foxglove bridge: ``python -m services.foxglove_bridge --config F --router EP --vid ID``.

Serves the bus to the Foxglove app over the Foxglove SDK's WebSocket
server (``[foxglove_bridge] ws_host``, ``ws_port``; default
``ws://127.0.0.1:8765``): the same channels as ``ins export --foxglove``
(``shared.export``): every key as JSON on ``/ins/{vid}/...``, and the
attitude and nav poses, the transforms and the GPS and nav fixes in
Foxglove's own schemas.  Each topic is decimated to ``max_rate_hz`` by the
messages' own ``t``.  A message that does not decode is counted in
``dropped`` and not forwarded.
"""

from __future__ import annotations

import sys

import foxglove

from services.foxglove_bridge.settings import FoxgloveBridgeSettings
from shared import keys, messages
from shared.export import FoxgloveConverter, json_copy
from shared.runtime import BusSettings, Service, load_service_config, service_args

NAME = "foxglove_bridge"


class BridgeService(Service):
    """The runtime with a Foxglove WebSocket server fed from its loop."""

    def __init__(self, bus: BusSettings, settings: FoxgloveBridgeSettings):
        super().__init__(NAME, bus)
        self.settings = settings
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=f"ins {self.vid}", host=settings.ws_host,
                                                port=settings.ws_port, context=self.context)
        except BaseException:
            super().close()
            raise
        self.converter = FoxgloveConverter(static_every_s=1.0)
        self._channels: dict[str, foxglove.Channel] = {}
        self._last_t: dict[str, float] = {}
        for k in settings.keyexprs:
            self.subscribe(k.format(vid=self.vid), None, self._on_sample)
        self.add_status(lambda: {"channels": len(self._channels)})

    def _due(self, topic: str, t_s: float) -> bool:
        if not self.settings.max_rate_hz:
            return True
        last = self._last_t.get(topic)
        if last is not None and 0.0 <= t_s - last < 1.0 / self.settings.max_rate_hz:
            return False
        self._last_t[topic] = t_s
        return True

    def _log(self, topic: str, encoding: str, schema: tuple[str, str, bytes] | None,
             data: bytes, t_ns: int):
        channel = self._channels.get(topic)
        if channel is None:
            fschema = None if schema is None else foxglove.Schema(
                name=schema[0], encoding=schema[1], data=schema[2])
            channel = self._channels[topic] = foxglove.Channel(
                topic, schema=fschema, message_encoding=encoding, context=self.context)
        channel.log(data, log_time=t_ns)
        self.tx += 1

    def _on_sample(self, key: str, payload: bytes):
        kind = keys.kind_of(key)
        try:
            msg = messages.decode(kind, payload) if kind in messages.SCHEMAS \
                else messages.unpack(payload)
        except messages.MessageError as exc:
            self.count_dropped(f"{key}: {exc}")
            return
        if not isinstance(msg, dict) or not isinstance(msg.get("t"), float):
            self.count_dropped(f"{key}: not a message with a time")
            return
        if not self._due(key, msg["t"]):
            return
        t_ns = round(msg["t"] * 1e9)
        topic, schema, data = json_copy(key, msg)
        self._log(topic, "json", schema, data, t_ns)
        for topic, fmsg in self.converter.convert(key, msg):
            s = type(fmsg).get_schema()
            self._log(topic, s.encoding, (s.name, s.encoding, bytes(s.data)), fmsg.encode(), t_ns)

    def close(self):
        try:
            self.server.stop()
        finally:
            super().close()


def main(argv=None) -> int:
    args = service_args("Foxglove bridge: the bus to the Foxglove app over WebSocket").parse_args(
        argv)
    bus, settings = load_service_config(args, NAME, FoxgloveBridgeSettings)
    try:
        service = BridgeService(bus, settings)
    except RuntimeError as exc:
        print(f"foxglove_bridge: cannot serve on {settings.ws_host}:{settings.ws_port}: {exc}",
              file=sys.stderr)
        return 1
    print(f"foxglove_bridge: serving ws://{settings.ws_host}:{service.server.port}", flush=True)
    service.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
