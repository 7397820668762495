"""Settings of the HMI (TOML table ``[hmi]``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class HmiSettings:
    """How the HMI serves its page and how much it keeps.

    http_host, http_port: where the web server listens (the page, its
        WebSocket and the CSV download).
    panel_rate_hz: rate of the frames sent to the browser; each frame holds
        the newest sample of every stream (the 100-1000 Hz streams are
        decimated to this rate, never forwarded sample by sample).
    history_s: length of the plotted and downloadable history.
    stale_after_s: a stream with no sample for this long is shown as stale.
    calib_poll_s: period of reading the heading service's calibration.
    query_timeout_s: how long a calibration get or put waits for a reply.
    """

    http_host: str = "127.0.0.1"
    http_port: int = 8080
    panel_rate_hz: float = 10.0
    history_s: float = 300.0
    stale_after_s: float = 3.0
    calib_poll_s: float = 5.0
    query_timeout_s: float = 2.0

    def __post_init__(self):
        if not 0 < self.http_port < 65536:
            raise ValueError(f"http_port must be 1..65535, got {self.http_port}")
        if not 0.5 <= self.panel_rate_hz <= 50.0:
            raise ValueError(f"panel_rate_hz must be 0.5..50, got {self.panel_rate_hz}")
        for name in ("history_s", "stale_after_s", "calib_poll_s", "query_timeout_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")

    @property
    def url(self) -> str:
        return f"http://{self.http_host}:{self.http_port}/"
