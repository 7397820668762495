"""Settings of the recorder (TOML table ``[recorder]``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RecorderSettings:
    """Where and how the recorder writes.

    folder: where recordings go (created if missing); files are named
        ``{vid}-YYYYmmdd-HHMMSS.mcap`` by their local start time.
    keyexprs: key expressions recorded; ``{vid}`` is the vehicle id.
    rotate_bytes: a new file once the current one holds this many bytes.
    rotate_s: a new file once the current one spans this long.
    flush_period_s: a chunk is written out (and, with ``fsync``, to disk)
        within this long of its first sample: the most a crash loses.
    fsync: sync each chunk to disk (survives a power cut, not only a killed
        process).
    retry_s: after a write error (disk full, folder gone or unwritable), a
        new file is tried this often; samples in between are counted in
        ``dropped``.
    keep_bytes: delete this recorder's oldest files while all of them
        together hold more than this; 0 keeps everything.
    """

    folder: str = "recordings"
    keyexprs: tuple[str, ...] = ("ins/{vid}/**",)
    rotate_bytes: int = 256 * 2**20
    rotate_s: float = 3600.0
    flush_period_s: float = 0.5
    fsync: bool = True
    retry_s: float = 1.0
    keep_bytes: int = 0

    def __post_init__(self):
        if not self.keyexprs:
            raise ValueError("keyexprs must name at least one key expression")
        for name in ("rotate_s", "flush_period_s", "retry_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")
        if self.rotate_bytes <= 0 or self.keep_bytes < 0:
            raise ValueError("rotate_bytes must be > 0 and keep_bytes >= 0")
