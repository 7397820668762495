"""Zenoh key expressions of the INS bus (interface section 4).

Every key string of the project is built here; no service spells a key.
"""

DEFAULT_VID = "uav0"
ROOT = "ins"


def _key(vid: str, *parts: str) -> str:
    if not vid or "/" in vid or "*" in vid:
        raise ValueError(f"invalid vehicle id {vid!r}")
    return "/".join((ROOT, vid) + parts)


def imu_raw(vid: str) -> str:
    return _key(vid, "imu", "raw")


def imu(vid: str) -> str:
    return _key(vid, "imu")


def gps(vid: str) -> str:
    return _key(vid, "gps")


def attitude(vid: str) -> str:
    return _key(vid, "attitude")


def heading(vid: str) -> str:
    return _key(vid, "heading")


def nav(vid: str) -> str:
    return _key(vid, "nav")


def nav_origin(vid: str) -> str:
    return _key(vid, "nav", "origin")


def nav_claim(vid: str) -> str:
    """A navigator taking over ``nav`` (project extension, see shared.navigator)."""
    return _key(vid, "nav", "claim")


def diag(vid: str, service: str) -> str:
    return _key(vid, "diag", service)


def status(vid: str, service: str) -> str:
    return _key(vid, "status", service)


def progress(vid: str, service: str) -> str:
    """Data time an estimator has handled its inputs up to (project extension: what
    ``ins replay`` paces itself by, ``shared.shell``)."""
    return _key(vid, "progress", service)


def alive(vid: str, service: str) -> str:
    return _key(vid, "alive", service)


def truth(vid: str, what: str) -> str:
    """Simulator ground truth (project extension): ``what`` is ``nav`` or ``imu``."""
    return _key(vid, "truth", what)


def calib_mag(vid: str) -> str:
    """Queryable holding the magnetometer calibration (get and put)."""
    return _key(vid, "calib", "mag")


def odometry(vid: str) -> str:
    """Optional speed source for dead reckoning (project extension)."""
    return _key(vid, "odom")


def inputs(vid: str) -> str:
    """Every single-chunk key of a vehicle (``imu``, ``gps``, ``attitude``, ``heading``,
    ``nav``, ``odom``): one subscription for an estimator's inputs."""
    return _key(vid, "*")


def all_keys(vid: str = "*") -> str:
    return f"{ROOT}/{vid}/**"


def kind_of(key: str) -> str | None:
    """Message kind (a key of ``shared.messages.SCHEMAS``) for a concrete key.

    Returns None for keys that are not part of the bus vocabulary.
    """
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    rest = parts[2:]
    if rest == ["imu", "raw"]:
        return "imu_raw"
    if len(rest) == 1 and rest[0] in ("imu", "gps", "attitude", "heading", "nav", "odom"):
        return rest[0]
    if rest == ["nav", "origin"]:
        return "nav_origin"
    if rest == ["nav", "claim"]:
        return "nav_claim"
    if len(rest) == 2 and rest[0] in ("diag", "status", "truth", "progress"):
        return rest[0] if rest[0] != "truth" else f"truth_{rest[1]}"
    if rest == ["calib", "mag"]:
        return "calib_mag"
    return None


_BY_KIND = {"imu": imu, "imu_raw": imu_raw, "gps": gps, "attitude": attitude,
            "heading": heading, "nav": nav, "nav_origin": nav_origin, "nav_claim": nav_claim,
            "odom": odometry, "calib_mag": calib_mag}


def of_kind(vid: str, kind: str, service: str | None = None) -> str:
    """The key messages of ``kind`` travel on (``diag``, ``status`` and ``progress`` need
    the ``service``)."""
    if kind in ("diag", "status", "progress"):
        if service is None:
            raise ValueError(f"the {kind} key needs a service name")
        return {"diag": diag, "status": status, "progress": progress}[kind](vid, service)
    try:
        return _BY_KIND[kind](vid)
    except KeyError:
        raise ValueError(f"no key for message kind {kind!r}") from None
