"""Who may join the bus and what each may do: credentials, access control, certificates.

A deployment with access control has four bus users, one per role:

=========  ==================================================================
role       may
=========  ==================================================================
vehicle    everything on ``ins/{vid}/**``: the vehicle's services
ground     the same: the ground station's router (its link to the vehicle)
           and its services (smoother, recorder, HMI)
operator   what a laptop may, and also put ``nav/claim`` and send queries to
           ``calib/mag`` (a query with a payload sets the calibration)
laptop     subscribe, query (but not ``calib/mag``) and read liveliness on
           ``ins/{vid}/**``; publish nothing, answer no query, hold no token
=========  ==================================================================

Everything else is denied (Zenoh's ACL, default deny), and a client without
valid credentials gets no session at all.  A router's ACL governs only what
passes through that router, so every session of ours is a client or a
router that never accepts links from peers (``shared.runtime.zenoh_config``).

A router's own uplink to another router (the ground's router connecting to
the vehicle's) carries no user name on the side that opened it: the ground
router knows the vehicle's router by the certificate it showed (common name
``ROUTER_CN``), so a ground router with access control needs TLS on that link.

Files (never committed; ``deploy/up`` writes them into the run dir, or a
folder the profile names): ``users.txt`` (``user:password`` per line, the
routers' dictionary), ``<role>.cred`` (one ``user:password``, what a process
of that role authenticates with), ``acl.json``.  Certificates:
``make_certs`` (``deploy/certs DIR``) writes a CA, one router certificate
for every router host, and one client certificate for mutual TLS.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
from pathlib import Path

ROLES = ("vehicle", "ground", "operator", "laptop")
SERVICE_ROLES = ("vehicle", "ground")
ROUTER_CN = "ins-router"
CLIENT_CN = "ins-client"

_READ = ["declare_subscriber", "query", "liveliness_query", "declare_liveliness_subscriber"]
_DELIVER = ["put", "delete", "reply", "liveliness_token"]
_ALL = sorted(set(_READ + _DELIVER + ["declare_queryable"]))


class SecurityError(ValueError):
    """A credentials, ACL or certificate file that cannot be used."""


def readable(path: str) -> str:
    """``path`` when it is a readable file, else a SecurityError naming it."""
    if not os.access(path, os.R_OK) or not os.path.isfile(path):
        raise SecurityError(f"cannot read {path}")
    return str(path)


def read_credentials(path: str) -> tuple[str, str]:
    """(user, password) from a file holding ``user:password``."""
    text = Path(readable(path)).read_text().strip()
    user, sep, password = text.partition(":")
    if not sep or not user or not password or "\n" in text:
        raise SecurityError(f"{path}: expected one line user:password")
    return user, password


def read_json(path: str) -> dict:
    try:
        return json.loads(Path(readable(path)).read_text())
    except ValueError as exc:
        raise SecurityError(f"{path}: {exc}") from None


def _write_private(path: Path, text: str):
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


def make_credentials(folder: str | Path) -> dict[str, Path]:
    """Make (once) a password per role in ``folder``; role -> its ``.cred`` file.

    Existing files are kept, so copies on laptops and on the ground station
    stay valid across ``deploy/down`` and ``up``.  The folder and files are
    readable by their owner only.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    creds = {role: folder / f"{role}.cred" for role in ROLES}
    for role, path in creds.items():
        if not path.exists():
            _write_private(path, f"{role}:{secrets.token_urlsafe(24)}\n")
    users = "".join(f"{':'.join(read_credentials(str(p)))}\n" for p in creds.values())
    _write_private(folder / "users.txt", users)
    return creds


def acl(vid: str, uplink_cert_cn: str | None = None) -> dict:
    """Zenoh's ``access_control`` block for the roles above on vehicle ``vid``.

    uplink_cert_cn: a router's uplink (shows no user name) is trusted as a
        service when the router at its other end showed a certificate with
        this common name.
    """
    scope = [f"ins/{vid}/**"]
    rules = [
        {"id": "service", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": _ALL, "key_exprs": scope},
        {"id": "read", "permission": "allow", "flows": ["ingress"], "messages": _READ,
         "key_exprs": scope},
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": _DELIVER,
         "key_exprs": scope},
        {"id": "no-calibration", "permission": "deny", "flows": ["ingress"],
         "messages": ["query"], "key_exprs": [f"ins/{vid}/calib/mag"]},
        {"id": "claim", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": [f"ins/{vid}/nav/claim"]},
    ]
    subjects = [{"id": role, "usernames": [role]} for role in ROLES]
    service_subjects = list(SERVICE_ROLES)
    if uplink_cert_cn is not None:
        subjects.append({"id": "uplink", "cert_common_names": [uplink_cert_cn]})
        service_subjects.append("uplink")
    policies = [
        {"id": "services", "rules": ["service"], "subjects": service_subjects},
        {"id": "operator", "rules": ["read", "deliver", "claim"], "subjects": ["operator"]},
        {"id": "laptop", "rules": ["read", "deliver", "no-calibration"], "subjects": ["laptop"]},
    ]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def write_acl(path: str | Path, vid: str, uplink_cert_cn: str | None = None) -> Path:
    path = Path(path)
    _write_private(path, json.dumps(acl(vid, uplink_cert_cn), indent=1) + "\n")
    return path


# ---- certificates -------------------------------------------------------------------

def make_certs(folder: str | Path, hosts: list[str], days: int = 825) -> dict[str, Path]:
    """A CA, a router certificate for ``hosts`` and a client certificate, in ``folder``.

    hosts: names and addresses the routers are reached at (``localhost``,
        127.0.0.1 and ::1 are always included: the local services connect
        there).  Returns name -> path: ``ca`` (``ca.pem``), ``router``,
        ``router_key``, ``client``, ``client_key``; ``ca.key`` stays in the
        folder to issue more (keep it off the vehicle).
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.timezone.utc)
    start, end = now - dt.timedelta(minutes=5), now + dt.timedelta(days=days)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def save(key, cert, stem: str) -> tuple[Path, Path]:
        key_path, cert_path = folder / f"{stem}.key", folder / f"{stem}.pem"
        _write_private(key_path, key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption()).decode())
        cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        return cert_path, key_path

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name("INS deployment CA")
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(True, False, False, False, False, True, True, False,
                                       False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                         critical=False)
          .sign(ca_key, hashes.SHA256()))
    ca_path, _ = save(ca_key, ca, "ca")

    def leaf(cn: str, sans: list[str]):
        key = ec.generate_private_key(ec.SECP256R1())
        alt = []
        for h in dict.fromkeys(sans):
            try:
                alt.append(x509.IPAddress(ipaddress.ip_address(h)))
            except ValueError:
                alt.append(x509.DNSName(h))
        cert = (x509.CertificateBuilder().subject_name(name(cn)).issuer_name(ca_name)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                    ca_key.public_key()), critical=False)
                .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                .sign(ca_key, hashes.SHA256()))
        return save(key, cert, cn)

    router, router_key = leaf(ROUTER_CN, ["localhost", "127.0.0.1", "::1", *hosts])
    client, client_key = leaf(CLIENT_CN, [CLIENT_CN])
    return {"ca": ca_path, "router": router, "router_key": router_key, "client": client,
            "client_key": client_key}


def tls_files(folder: str | Path) -> dict[str, str]:
    """The paths ``make_certs`` wrote in ``folder`` (each checked readable)."""
    folder = Path(folder)
    names = {"ca": "ca.pem", "router": f"{ROUTER_CN}.pem", "router_key": f"{ROUTER_CN}.key",
             "client": f"{CLIENT_CN}.pem", "client_key": f"{CLIENT_CN}.key"}
    return {k: readable(str((folder / v).resolve())) for k, v in names.items()}
