"""A secure swarm (`--secure`): the run's certificates, and which component may put and subscribe where.

Identities: a CA signs one certificate per component, whose common name is the component's name
(`coordinator`, `plant`, `topology`, `agent-<id>`). A certificate directory holds `ca.pem`, every
component's `<name>.pem` (its roster: the components the access control knows) and the private keys
`<name>.key` of the components that run on this host. `make_certs` writes a new set (`voltswarm certs`);
`identity` checks a directory for one component and names what is wrong with it. A run's throwaway set
(`make_set`) lives in memory only: the launcher hands each component its identity on its standard input
(`Identity.to_line`, read with `--certs -`), and Zenoh takes the certificates and keys as base64 settings, so
no key of a throwaway set is ever written to disk, whatever becomes of the launcher.

Every Zenoh link is TLS with mutual authentication (a peer without a certificate of the CA is refused).
The server name is not checked against the address (peers find each other by address, through gossip):
what a peer may do is decided by its certificate's common name alone, through `access_control`, which
every component of a run applies to what it receives from each peer (ingress) and to what it sends to each
(egress: a peer is sent only what it may subscribe to, even before its subscriptions are known): agent i may
put only its set point (to/plant/sp/i), its state to its neighbours (to/agent-*/state/i), its own reports and its
join request, and subscribe only to the measurements and its own mailbox; the plant server only the
measurements, the clock and its reports; the topology controller only link commands and its report; the
coordinator only the run's control messages and the configurations. Everything else is denied and never
reaches the component's code. A router (`voltswarm router`, certificate `router`) may forward anything of the
run: it applies the same rules to the peers connected to it. A holder of agent i's key can still act as agent
i: keep keys on their host.
"""

from __future__ import annotations

import argparse
import base64
import datetime
import json
import os
import re
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from voltswarm.errors import InputError

CA_CERT, CA_KEY = "ca.pem", "ca.key"
COORDINATOR = "coordinator"
FIXED = ("coordinator", "plant", "topology")
ROUTER = "router"  # optional: a router between peers that cannot reach each other
ADV = "@adv"  # the key chunk under which zenoh-ext's advanced publishers heartbeat and serve their caches
NAME = re.compile(r"^(coordinator|plant|topology|router|agent-[A-Za-z0-9_.-]{1,64})$")
DAYS = 30  # validity of a certificate made by `make_certs`
KEY_MODE = 0o600

_EVERYTHING = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
               "declare_liveliness_subscriber", "liveliness_query"]


def component_names(agent_ids: Iterable[str]) -> list[str]:
    """Every component of a run with these agents, as certificates name them."""
    return [*FIXED, *(f"agent-{a}" for a in agent_ids)]


# -- certificates ------------------------------------------------------------------------------------------------


def _crypto() -> Any:
    from cryptography import x509  # imported here: only secure runs pay for it

    return x509


def _write(path: Path, data: bytes, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, mode)  # whatever the umask


def make_certs(directory: Path, names: Sequence[str], *, days: int = DAYS, ca_name: str = "voltswarm run CA") -> None:
    """A new CA (ca.pem, ca.key) and one certificate and key per component name in `directory`, keys readable by
    their owner only (0600), the directory created 0700. InputError if it already holds a CA or one of the files."""
    cert_set = make_set(names, days=days, ca_name=ca_name)
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    taken = [f for f in cert_set if (directory / f).exists()]
    if taken:
        raise InputError(str(directory), f"already holds {', '.join(taken)}: make a new set in an empty directory "
                         "(or delete the old one)")
    for file, data in cert_set.items():
        _write(directory / file, data, KEY_MODE if file.endswith(".key") else 0o644)


def make_set(names: Sequence[str], *, days: int = DAYS, ca_name: str = "voltswarm run CA") -> dict[str, bytes]:
    """A new CA and one certificate and key per component name, in memory: {file name: PEM bytes} as `make_certs`
    writes them (ca.pem, ca.key, <name>.pem, <name>.key)."""
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    x509 = _crypto()
    bad = [n for n in names if not NAME.match(n)]
    if bad:
        raise InputError("certs", f"component names {', '.join(map(repr, bad))}: expected coordinator, plant, topology "
                         "or agent-<id>")
    out: dict[str, bytes] = {}
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    def pem_key(k: Any) -> bytes:
        return bytes(k.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                     serialization.NoEncryption()))

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ca_name)])
    ca = (x509.CertificateBuilder().subject_name(ca_subject).issuer_name(ca_subject).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    out[CA_CERT], out[CA_KEY] = ca.public_bytes(serialization.Encoding.PEM), pem_key(ca_key)
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])).issuer_name(ca_subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .add_extension(x509.SubjectAlternativeName([x509.DNSName(name)]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        out[f"{name}.pem"], out[f"{name}.key"] = cert.public_bytes(serialization.Encoding.PEM), pem_key(key)
    return out


@dataclass(frozen=True)
class Identity:
    """One component's TLS material (PEM bytes: the run's CA certificate, its own certificate and private key), the
    roster of its run (the component names with a certificate), and where it came from (for messages)."""

    name: str
    ca: bytes
    cert: bytes
    key: bytes = field(repr=False)
    roster: tuple[str, ...]
    source: str = "the launcher"

    def to_line(self) -> bytes:
        """One line of JSON, for the component's standard input (`--certs -`, `from_line`)."""
        return json.dumps({"name": self.name, "ca": self.ca.decode(), "cert": self.cert.decode(),
                           "key": self.key.decode(), "roster": list(self.roster)}).encode() + b"\n"

    @classmethod
    def from_line(cls, line: bytes, name: str) -> Identity:
        """The identity `to_line` wrote, for component `name` (InputError if it is not that)."""
        try:
            d = json.loads(line)
            ident = cls(str(d["name"]), d["ca"].encode(), d["cert"].encode(), d["key"].encode(),
                        tuple(str(r) for r in d["roster"]), "standard input")
        except (ValueError, KeyError, TypeError, AttributeError):
            raise InputError("--certs -", "standard input did not hold an identity (one JSON line, as `voltswarm run` "
                             "hands it to its components): give --certs DIR instead") from None
        if ident.name != name:
            raise InputError("--certs -", f"standard input holds the identity of {ident.name}, not {name}")
        return ident


def set_identity(cert_set: dict[str, bytes], name: str) -> Identity:
    """Component `name`'s identity in a set `make_set` made (its roster: every certificate of the set)."""
    roster = tuple(sorted(f.removesuffix(".pem") for f in cert_set if f.endswith(".pem") and f != CA_CERT))
    return Identity(name, cert_set[CA_CERT], cert_set[f"{name}.pem"], cert_set[f"{name}.key"], roster)


def _load_cert(path: Path, what: str) -> Any:
    x509 = _crypto()
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except FileNotFoundError:
        raise InputError(str(path), f"missing: the {what}; `voltswarm certs DIR --agents ...` makes a set") from None
    except (OSError, ValueError) as exc:
        raise InputError(str(path), f"not a PEM certificate ({exc}): the {what}") from None


def _common_name(cert: Any) -> str:
    from cryptography.x509.oid import NameOID

    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else ""


def _roster(directory: Path, ca: Any) -> list[str]:
    """The components with a certificate in `directory`, each checked: named for its common name, signed by `ca`,
    valid now."""
    now = datetime.datetime.now(datetime.UTC)
    roster = []
    for path in sorted(directory.glob("*.pem")):
        cn = path.stem
        if path.name == CA_CERT or not NAME.match(cn):
            continue
        cert = _load_cert(path, f"certificate of {cn}")
        if _common_name(cert) != cn:
            raise InputError(str(path), f"its common name is {_common_name(cert)!r}, not {cn!r}: a component's "
                             "certificate must be named <its common name>.pem")
        try:
            cert.verify_directly_issued_by(ca)
        except Exception:  # the signature, the issuer or the algorithm
            raise InputError(str(path), f"not signed by {directory / CA_CERT}: sign it with the run's CA") from None
        if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
            raise InputError(str(path), f"not valid now (valid {cert.not_valid_before_utc:%Y-%m-%d %H:%M} to "
                             f"{cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC): make a new one")
        roster.append(cn)
    return roster


def identity(directory: Path, name: str) -> Identity:
    """Check `directory` for component `name`: ca.pem, its certificate (signed by that CA, its common name `name`,
    valid now) and its private key (matching, readable by its owner only); every other <component>.pem there is
    checked likewise and makes the roster. InputError naming the file and what to do."""
    from cryptography.hazmat.primitives import serialization

    if not directory.is_dir():
        raise InputError(str(directory), "no such directory: give --certs the directory `voltswarm certs` wrote")
    roster = _roster(directory, _load_cert(directory / CA_CERT, "run's CA certificate"))
    if name not in roster:
        make = "--agents ... --router` makes one" if name == ROUTER else "--agents ...` makes one for every component"
        raise InputError(str(directory / f"{name}.pem"), f"missing: {name}'s certificate; `voltswarm certs DIR {make}")
    if COORDINATOR not in roster:
        raise InputError(str(directory / f"{COORDINATOR}.pem"), "missing: every component needs the coordinator's "
                         "certificate in its directory (the certificates are the roster of the run)")
    key_path = directory / f"{name}.key"
    try:
        mode = key_path.stat().st_mode
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except FileNotFoundError:
        raise InputError(str(key_path), f"missing: {name}'s private key (it stays on the host that runs {name})") from None
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(str(key_path), f"not an unencrypted PEM private key ({exc})") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise InputError(str(key_path), f"readable by others (mode {stat.S_IMODE(mode):o}): chmod 600 {key_path}")
    cert = _load_cert(directory / f"{name}.pem", f"certificate of {name}")
    if key.public_key() != cert.public_key():
        raise InputError(str(key_path), f"does not belong to {directory / f'{name}.pem'}")
    return Identity(name, (directory / CA_CERT).read_bytes(), (directory / f"{name}.pem").read_bytes(),
                    key_path.read_bytes(), tuple(roster), str(directory))


def missing(identity_: Identity, names: Iterable[str]) -> list[str]:
    """The components of a run whose certificate is not in the roster (their messages would all be denied)."""
    return [n for n in names if n not in identity_.roster]


# -- access control ----------------------------------------------------------------------------------------------


def _grants(root: str, name: str) -> dict[str, list[str]]:
    """{Zenoh ACL message: key expressions} that component `name` may send (as seen by the one receiving it)."""
    if name == ROUTER:  # it forwards every component's messages, having applied these same rules to their senders
        return {m: [f"{root}/**", f"{root}/**/{ADV}/**"] for m in _EVERYTHING}
    to, common = f"{root}/to", {"liveliness_token": [f"{root}/alive/{name}"],
                                "declare_liveliness_subscriber": [f"{root}/alive/**"],
                                "liveliness_query": [f"{root}/alive/**"]}
    if name == COORDINATOR:  # the recorder's subscriptions also take the heartbeats of, and query, `recorded` caches
        return {**common, "put": [f"{to}/plant/fault", f"{to}/*/ctl"],
                "declare_subscriber": [f"{to}/recorder/**", f"{to}/recorder/**/{ADV}/**", f"{to}/launcher/**"],
                "query": [f"{to}/recorder/**/{ADV}/**"],
                "declare_queryable": [f"{root}/config/**"], "reply": [f"{root}/config/**", f"{root}/alive/**"]}
    if name == "plant":
        return _recorded({**common, "put": [f"{root}/meas", f"{root}/meas/stop", f"{to}/recorder/end",
                                            f"{to}/topology/clock", f"{to}/topology/end", f"{to}/topology/sync",
                                            f"{to}/launcher/fault"],
                          "declare_subscriber": [f"{to}/plant/**"], "query": [f"{root}/config/plant"],
                          "reply": [f"{root}/alive/**"]}, f"{to}/recorder/plant", f"{to}/recorder/process/plant")
    if name == "topology":
        return _recorded({**common, "put": [f"{to}/*/links"], "declare_subscriber": [f"{to}/topology/**"],
                          "query": [f"{root}/config/topology"], "reply": [f"{root}/alive/**"]},
                         f"{to}/recorder/topology", f"{to}/recorder/process/topology")
    agent = name.removeprefix("agent-")
    return _recorded({**common, "put": [f"{to}/plant/sp/{agent}", f"{to}/*/state/{agent}", f"{to}/topology/join/{agent}"],
                      "declare_subscriber": [f"{root}/meas/**", f"{to}/{name}/**"], "query": [f"{root}/config/{name}"],
                      "reply": [f"{root}/alive/**"]}, f"{to}/recorder/agent/{agent}", f"{to}/recorder/process/{name}")


def _recorded(grants: dict[str, list[str]], *keys: str) -> dict[str, list[str]]:
    """`grants` with the keys of the component's TELEMETRY publishers (`voltswarm.runtime.bus.RecordedPublisher`):
    it puts on them and heartbeats on their `ADV` keys, and answers the recorder's queries for its cache there with
    the samples it cached, on the keys they were put on."""
    adv = [f"{k}/{ADV}/**" for k in keys]
    return {**grants, "put": [*grants["put"], *keys, *adv], "declare_queryable": adv,
            "reply": [*grants["reply"], *keys, *adv]}


def access_control(run_id: str, roster: Sequence[str]) -> dict[str, Any]:
    """Zenoh's `access_control` configuration of a run (the same for every component): default deny; what each
    component of the roster may send, by its certificate's common name (ingress); and what each may be sent
    (egress): only puts on keys it may subscribe to, queries to keys it may answer and replies on keys it may read.
    Egress is needed as well: a publisher sends to a peer that just joined before it knows that peer's
    subscriptions, so ingress rules alone let a holder of agent i's key read a few messages meant for others."""
    root = f"voltswarm/{run_id}"
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for i, name in enumerate(roster):
        ids = []
        for flow, allowed in (("ingress", _grants(root, name)), ("egress", _receives(root, name))):
            for message, keys in allowed.items():
                if not keys:
                    continue
                ids.append(f"c{i}-{flow}-{message}")
                rules.append({"id": ids[-1], "messages": [message], "flows": [flow], "permission": "allow",
                              "key_exprs": keys})
        subjects.append({"id": f"c{i}", "cert_common_names": [name]})
        policies.append({"rules": ids, "subjects": [f"c{i}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _receives(root: str, name: str) -> dict[str, list[str]]:
    """{Zenoh ACL message: key expressions} component `name` may be sent: the puts it may subscribe to, queries
    to the keys its queryables answer, replies on whatever it may read (a cache answers on the keys it recorded,
    not on the key asked), and every declaration and liveliness query of the run (they carry key expressions, no
    data, and routing needs them)."""
    grants = _grants(root, name)
    if name == ROUTER:
        return grants
    run = [f"{root}/**", f"{root}/**/{ADV}/**"]
    reads = [*grants["declare_subscriber"], *grants.get("query", []), *grants["liveliness_query"]]
    return {"put": grants["declare_subscriber"], "query": grants.get("declare_queryable", []), "reply": reads,
            **{m: run for m in ("declare_subscriber", "declare_queryable", "liveliness_token",
                                "declare_liveliness_subscriber", "liveliness_query")}}


def tls_config(identity_: Identity) -> dict[str, Any]:
    """Zenoh's transport/link settings for mutual TLS with this identity (TLS links only), the certificates and the
    key given as base64 (no file is read, none need exist)."""
    pems = {"root_ca_certificate": identity_.ca, "listen_certificate": identity_.cert,
            "listen_private_key": identity_.key, "connect_certificate": identity_.cert,
            "connect_private_key": identity_.key}
    return {"protocols": ["tls"], "tls": {**{f"{k}_base64": base64.b64encode(v).decode() for k, v in pems.items()},
                                          "enable_mtls": True, "verify_name_on_connect": False}}


def secure_arguments(p: argparse.ArgumentParser, certs_help: str, default_on: bool = False) -> None:
    """--secure and --certs, for run, record, soak, the router and the component commands (`default_on`: a command
    that is secure unless told --insecure, where --secure stays accepted)."""
    p.add_argument("--secure", action="store_true", help="mutual TLS on every link (tls/ endpoints only) and access "
                   "control: each component may put only on its own keys (docs/concepts/security.md)"
                   + ("; the default, --insecure turns it off" if default_on else ""))
    p.add_argument("--certs", type=Path, default=None, metavar="DIR", help=certs_help)
