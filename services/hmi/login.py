"""Who may change things from the HMI page: named operators, their passwords, their sessions.

Everyone who reaches the page may watch it (unless the deployment says
otherwise, ``HmiSettings.public_read``); changing the magnetometer
calibration or swapping the navigator needs a login as one of the operators
the deployment names.  ``operators_file`` holds one ``name:hash`` line per
operator, the hash PBKDF2-HMAC-SHA256 (``pbkdf2_sha256$iterations$salt$hash``,
base64 salt and hash), so the file on the vehicle holds no password.

``deploy/up`` makes it from the profile's ``hmi_operators`` (a random
password per name, in ``hmi-<name>.password`` beside it, readable by the
deployment's owner only); ``python -m services.hmi.login FILE NAME`` sets a
name's password by hand (asked for on the terminal, or read from stdin).

Pure: ``Sessions`` takes the time as an argument.
"""

from __future__ import annotations

import base64
import getpass
import hashlib
import hmac
import os
import secrets
import sys
from pathlib import Path

ITERATIONS = 200_000
NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")
MAX_FAILURES = 5  # failed logins of one name within FAILURE_WINDOW_S lock it for that long
FAILURE_WINDOW_S = 60.0


def _b64(b: bytes) -> str:
    return base64.b64encode(b).decode("ascii")


def hash_password(password: str, salt: bytes | None = None,
                  iterations: int = ITERATIONS) -> str:
    salt = os.urandom(16) if salt is None else salt
    digest = hashlib.pbkdf2_hmac("sha256", password.encode(), salt, iterations)
    return f"pbkdf2_sha256${iterations}${_b64(salt)}${_b64(digest)}"


def verify_password(password: str, encoded: str) -> bool:
    try:
        scheme, iterations, salt, digest = encoded.split("$")
        if scheme != "pbkdf2_sha256":
            return False
        got = hashlib.pbkdf2_hmac("sha256", password.encode(), base64.b64decode(salt),
                                  int(iterations))
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(got, base64.b64decode(digest))


def check_name(name: str) -> str:
    if not name or len(name) > 64 or not set(name) <= NAME_CHARS:
        raise ValueError(f"operator name {name!r}: 1-64 of letters, digits, '.', '_', '-'")
    return name


def read_operators(path: str | Path) -> dict[str, str]:
    """name -> password hash, from an operators file (ValueError naming a bad line)."""
    out = {}
    for i, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        name, sep, encoded = line.strip().partition(":")
        if not sep or not encoded.startswith("pbkdf2_sha256$"):
            raise ValueError(f"{path}:{i}: expected name:pbkdf2_sha256$...")
        out[check_name(name)] = encoded
    return out


def _write_private(path: Path, text: str):
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


def set_password(path: str | Path, name: str, password: str):
    """Add ``name`` to the operators file (made if absent) or change its password."""
    path = Path(path)
    users = read_operators(path) if path.exists() else {}
    users[check_name(name)] = hash_password(password)
    _write_private(path, "".join(f"{n}:{h}\n" for n, h in users.items()))


def make_operators(folder: str | Path, names: list[str]) -> Path:
    """The operators file for ``names`` in ``folder``, each with a random password.

    A name's password is made once (``hmi-<name>.password``) and kept across
    deployments; the operators file is rewritten to hold exactly ``names``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    lines = []
    for name in names:
        pw_path = folder / f"hmi-{check_name(name)}.password"
        if not pw_path.exists():
            _write_private(pw_path, secrets.token_urlsafe(12) + "\n")
        lines.append(f"{name}:{hash_password(pw_path.read_text().strip())}\n")
    path = folder / "hmi-operators.txt"
    _write_private(path, "".join(lines))
    return path


class Sessions:
    """Logged-in operators by session token, with expiry and a lock after failures."""

    def __init__(self, operators: dict[str, str], lifetime_s: float):
        self.operators = operators
        self.lifetime_s = lifetime_s
        self._tokens: dict[str, tuple[str, float]] = {}
        self._failures: dict[str, list[float]] = {}

    def login(self, name: str, password: str, now_s: float) -> str | None:
        """A new session token, or None (wrong name or password, or locked)."""
        fails = [t for t in self._failures.get(name, []) if now_s - t < FAILURE_WINDOW_S]
        if len(fails) >= MAX_FAILURES:
            self._failures[name] = fails
            return None
        encoded = self.operators.get(name)
        if encoded is None or not verify_password(password, encoded):
            if encoded is not None:
                self._failures[name] = fails + [now_s]
            return None
        self._failures.pop(name, None)
        self._tokens = {t: v for t, v in self._tokens.items() if v[1] > now_s}
        token = secrets.token_urlsafe(32)
        self._tokens[token] = (name, now_s + self.lifetime_s)
        return token

    def user_of(self, token: str | None, now_s: float) -> str | None:
        entry = self._tokens.get(token) if token else None
        if entry is None or entry[1] <= now_s:
            return None
        return entry[0]

    def logout(self, token: str | None):
        self._tokens.pop(token, None)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m services.hmi.login OPERATORS_FILE NAME", file=sys.stderr)
        return 2
    path, name = args
    password = getpass.getpass(f"password for {name}: ") if sys.stdin.isatty() else \
        sys.stdin.readline().rstrip("\n")
    if len(password) < 8:
        print("a password needs 8 characters or more", file=sys.stderr)
        return 1
    set_password(path, name, password)
    print(f"{name} can now log in to the HMI ({path})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
