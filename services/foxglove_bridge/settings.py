"""Settings of the Foxglove bridge (TOML table ``[foxglove_bridge]``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FoxgloveBridgeSettings:
    """Where the bridge listens and what it forwards.

    ws_host, ws_port: the WebSocket server's address ("0.0.0.0" to let a
        laptop on the vehicle's network in).
    keyexprs: key expressions forwarded; ``{vid}`` is the vehicle id.
    max_rate_hz: at most this many messages a second per topic (the 100 Hz+
        streams are decimated for a radio link; 0 forwards every message).
    """

    ws_host: str = "127.0.0.1"
    ws_port: int = 8765
    keyexprs: tuple[str, ...] = ("ins/{vid}/**",)
    max_rate_hz: float = 50.0

    def __post_init__(self):
        if not 0 < self.ws_port < 65536:
            raise ValueError(f"ws_port must be 1..65535, got {self.ws_port}")
        if self.max_rate_hz < 0:
            raise ValueError("max_rate_hz must be >= 0")
        if not self.keyexprs:
            raise ValueError("keyexprs must name at least one key expression")
