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

    Who may do what (``services/hmi/login.py``):

    operators_file: ``name:hash`` lines of the operators who may log in and
        change the calibration or swap the navigator; None: nobody may.
    public_read: anyone who reaches the page may watch it and download the
        history; False: that needs a login too.
    session_h: how long a login lasts.
    nav_swap: offer the navigator swap button (``deploy/up`` sets it: the
        button runs ``deploy/swap nav ...`` of the deployment the HMI is in).
    allowed_origins: origins (``https://host:port``) whose pages may open the
        WebSocket besides the HMI's own page; any other origin is refused.
    allowed_hosts: names the page may be reached by besides IP addresses,
        ``localhost`` and this host's own name (a request naming any other
        host is refused: DNS rebinding).
    tls_cert_file, tls_key_file: serve HTTPS with this certificate (a login
        over plain HTTP crosses the network in clear).

    What any message may cost the page:

    max_payload_bytes: larger messages on the HMI's keys are dropped and counted.
    max_text_chars: longer strings are cut to this length.
    max_services: at most this many rows in the status table; a new service
        beyond it is dropped and counted until a row expires.
    status_expire_s: a service silent this long leaves the status table.
    """

    http_host: str = "127.0.0.1"
    http_port: int = 8080
    panel_rate_hz: float = 10.0
    history_s: float = 300.0
    stale_after_s: float = 3.0
    calib_poll_s: float = 5.0
    query_timeout_s: float = 2.0
    operators_file: str | None = None
    public_read: bool = True
    session_h: float = 12.0
    nav_swap: bool = False
    allowed_origins: tuple[str, ...] = ()
    allowed_hosts: tuple[str, ...] = ()
    tls_cert_file: str | None = None
    tls_key_file: str | None = None
    max_payload_bytes: int = 65536
    max_text_chars: int = 200
    max_services: int = 64
    status_expire_s: float = 60.0

    def __post_init__(self):
        if not 0 < self.http_port < 65536:
            raise ValueError(f"http_port must be 1..65535, got {self.http_port}")
        if not 0.5 <= self.panel_rate_hz <= 50.0:
            raise ValueError(f"panel_rate_hz must be 0.5..50, got {self.panel_rate_hz}")
        for name in ("history_s", "stale_after_s", "calib_poll_s", "query_timeout_s",
                     "session_h", "status_expire_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")
        for name in ("max_payload_bytes", "max_text_chars", "max_services"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        if (self.tls_cert_file is None) != (self.tls_key_file is None):
            raise ValueError("tls_cert_file and tls_key_file go together")

    @property
    def url(self) -> str:
        scheme = "http" if self.tls_cert_file is None else "https"
        return f"{scheme}://{self.http_host}:{self.http_port}/"
