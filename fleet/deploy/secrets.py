"""``fleet secrets``: credentials and a default-deny access-control list generated from the formation graph.

For a config and the endpoint clients reach the router at, it writes, into a
folder only its owner can read (0700, files 0600):

- ``users.txt``: the router's user dictionary (``user:password``, random passwords);
- ``router.json5``: a Zenoh router config: the listen endpoint, user/password
  authentication, and the access-control list;
- ``<process>.json5``: a complete client config per process (``world``,
  ``recorder``, the reference, each vehicle, ``launcher`` for the live
  table of ``fleet up``, and ``foxglove`` for its live view): mode client,
  the endpoint, its own credentials.

The list is default deny. Per subject (one per process):

- a vehicle puts only its own keys, subscribes to (and receives) only its
  leaders' ``pose``, ``refvel`` and ``heartbeat``, its own world pose and the
  world's heartbeat; it answers clock queries on its own ``time`` key and asks
  its leaders';
- the reference puts its own keys and hears the world's clock and heartbeat;
- the world puts its own keys and hears every ``cmd`` and every heartbeat;
- the recorder hears ``fleet/{run}/**`` and puts only its own heartbeat;
- the launcher only hears what the live table shows;
- the live view (``fleet up --foxglove``) hears ``fleet/{run}/**`` and puts nothing.

With a ``tls/`` endpoint it also makes a CA and the router's certificate (the
endpoint's host, ``localhost``, ``127.0.0.1`` and ``router`` as names) and the
client configs trust that CA, so no credential crosses a network in clear.
"""

from __future__ import annotations

import json
import os
import re
import secrets as random_secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus import keys
from bus.settings import ROUTER_DATA_QUEUE_BATCHES
from fleet.config import FleetConfig

ROUTER_FILE = "router.json5"
USERS_FILE = "users.txt"
CA_FILE = "ca.pem"
ROUTER_KEY_FILE = "router-key.pem"
ROUTER_CERT_FILE = "router-cert.pem"


class SecretsError(ValueError):
    """A secrets folder that cannot be used: the message names the process or file."""


@dataclass(frozen=True)
class Rights:
    """What one process may do, as key expressions per Zenoh message and flow (seen from the router)."""

    put: tuple[str, ...] = ()  # ingress puts: what it may publish
    hear: tuple[str, ...] = ()  # ingress declare_subscriber and egress put: what it may subscribe to and receive
    serve: tuple[str, ...] = ()  # its queryable: declare_queryable and reply ingress, query egress
    ask: tuple[str, ...] = ()  # query ingress, reply egress


def processes(config: FleetConfig) -> list[str]:
    """Every process that gets credentials: the world, the recorder, the reference, each vehicle, the launcher, the live view."""
    return [keys.WORLD, keys.RECORDER, config.reference.name, *config.graph.vehicles, keys.LAUNCHER, keys.FOXGLOVE]


def rights(config: FleetConfig) -> dict[str, Rights]:
    """Each process's rights, from the graph: a vehicle hears its leaders and nobody else."""
    run = config.run.name
    graph = config.graph
    world_beat = keys.heartbeat(run, keys.WORLD)

    def own(name: str) -> str:
        return f"fleet/{run}/{name}/**"

    table: dict[str, Rights] = {
        keys.WORLD: Rights(put=(own(keys.WORLD),), hear=(keys.of_kind(run, "cmd"), keys.heartbeats(run))),
        keys.RECORDER: Rights(put=(keys.heartbeat(run, keys.RECORDER),), hear=(keys.everything(run),)),
        config.reference.name: Rights(put=(own(config.reference.name),), hear=(keys.world_clock(run), world_beat),
                                      serve=(keys.time(run, config.reference.name),)),
        keys.LAUNCHER: Rights(hear=keys.live_table(run)),
        keys.FOXGLOVE: Rights(hear=(keys.everything(run),)),  # a viewer: it subscribes to what its clients take
    }
    for vehicle in graph.vehicles:
        leaders = graph.leaders(vehicle)
        hear = [keys.world_pose(run, vehicle), world_beat]
        for leader in leaders:
            hear += [keys.pose(run, leader), keys.refvel(run, leader), keys.heartbeat(run, leader)]
        table[vehicle] = Rights(put=(own(vehicle),), hear=tuple(hear), serve=(keys.time(run, vehicle),),
                                ask=tuple(keys.time(run, leader) for leader in leaders))
    return table


def access_control(config: FleetConfig) -> dict[str, Any]:
    """The router's ``access_control`` block: default deny, one subject and policy per process."""
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []

    def rule(name: str, what: str, messages: list[str], flows: list[str], key_exprs: tuple[str, ...]) -> str | None:
        if not key_exprs:
            return None
        rule_id = f"{name}-{what}"
        rules.append({"id": rule_id, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": list(key_exprs)})
        return rule_id

    for name, may in rights(config).items():
        ids = [
            rule(name, "put", ["put"], ["ingress"], may.put),
            rule(name, "subscribe", ["declare_subscriber"], ["ingress"], may.hear),
            rule(name, "receive", ["put"], ["egress"], may.hear),
            rule(name, "serve", ["declare_queryable", "reply"], ["ingress"], may.serve),
            rule(name, "queried", ["query"], ["egress"], may.serve),
            rule(name, "ask", ["query"], ["ingress"], may.ask),
            rule(name, "answered", ["reply"], ["egress"], may.ask),
        ]
        subjects.append({"id": f"subject-{name}", "usernames": [name]})
        policies.append({"id": f"policy-{name}", "rules": [i for i in ids if i is not None], "subjects": [f"subject-{name}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _host_of(endpoint: str) -> str:
    match = re.match(r"^[a-z-]+/(?P<host>\[[^\]]+\]|[^:/]+):\d+", endpoint)
    if match is None:
        raise SecretsError(f"--hub {endpoint!r}: expected PROTO/HOST:PORT, e.g. tls/127.0.0.1:7447")
    return match.group("host").strip("[]")


def _write_private(path: Path, text: str | bytes) -> None:
    data = text.encode() if isinstance(text, str) else text
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as stream:
        stream.write(data)
    os.chmod(path, 0o600)


def write_secrets(config: FleetConfig, hub: str, out: Path) -> list[Path]:
    """Write the secrets folder `out` for clients reaching the router at `hub`; returns the files written."""
    host = _host_of(hub)
    tls = hub.startswith("tls/")
    if not (hub.startswith("tcp/") or tls):
        raise SecretsError(f"--hub {hub!r}: use a tcp/ or tls/ endpoint")
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    names = processes(config)
    passwords = {name: random_secrets.token_urlsafe(24) for name in names}
    written = []
    users = out / USERS_FILE
    _write_private(users, "".join(f"{name}:{password}\n" for name, password in passwords.items()))
    written.append(users)
    link: dict[str, Any] = {}
    client_link: dict[str, Any] = {}
    if tls:
        from fleet.deploy.tls import make_ca_and_server_cert

        ca_pem, key_pem, cert_pem = make_ca_and_server_cert(host)
        for name, data in ((CA_FILE, ca_pem), (ROUTER_KEY_FILE, key_pem), (ROUTER_CERT_FILE, cert_pem)):
            _write_private(out / name, data)
            written.append(out / name)
        link = {"tls": {"listen_private_key": ROUTER_KEY_FILE, "listen_certificate": ROUTER_CERT_FILE}}
        client_link = {"tls": {"root_ca_certificate": CA_FILE}}
    router = {
        "mode": "router",
        "listen": {"endpoints": [hub]},
        "scouting": {"multicast": {"enabled": False}},
        # the router's deeper data queue, as bus.zenoh_bus gives an unsecured router (bus.settings.ROUTER_DATA_QUEUE_BATCHES)
        "transport": {"auth": {"usrpwd": {"dictionary_file": USERS_FILE}},
                      "link": {**link, "tx": {"queue": {"size": {"data": ROUTER_DATA_QUEUE_BATCHES}}}}},
        "access_control": access_control(config),
    }
    _write_private(out / ROUTER_FILE, "// fleet router config: generated by `fleet secrets`; file paths are relative to this folder\n"
                   + json.dumps(router, indent=2) + "\n")
    written.append(out / ROUTER_FILE)
    for name in names:
        client = {
            "mode": "client",
            "connect": {"endpoints": [hub], "timeout_ms": 15000},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": name, "password": passwords[name]}},
                          **({"link": client_link} if client_link else {})},
        }
        path = out / f"{name}.json5"
        _write_private(path, f"// fleet client config of process '{name}': generated by `fleet secrets`\n" + json.dumps(client, indent=2) + "\n")
        written.append(path)
    written += write_signing_keys(config, out / MAVLINK_KEYS)
    return written


MAVLINK_KEYS = "mavlink"  # the folder of the MAVLink vehicles' signing keys, in a secrets folder
SIGNING_KEY_BYTES = 32  # MAVLink 2 signing's secret key


def write_signing_keys(config: FleetConfig, out: Path) -> list[Path]:
    """A MAVLink 2 signing key for each MAVLink vehicle of `config`, ``out/NAME.key`` (64 hex digits, 0600)."""
    if not config.mavlink_vehicles:
        return []
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    written = []
    for name in config.mavlink_vehicles:
        path = out / f"{name}.key"
        _write_private(path, random_secrets.token_hex(SIGNING_KEY_BYTES) + "\n")
        written.append(path)
    return written


def signing_key(folder: Path, vehicle: str) -> bytes:
    """The MAVLink 2 signing key of `vehicle` in `folder` (``NAME.key``); :class:`SecretsError` naming the file."""
    path = folder / f"{vehicle}.key"
    try:
        text = path.read_text().strip()
    except OSError as error:
        raise SecretsError(f"no MAVLink signing key for {vehicle}: {path}: {error.strerror} (fleet secrets writes them)") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != SIGNING_KEY_BYTES:
        raise SecretsError(f"{path}: not a MAVLink signing key ({2 * SIGNING_KEY_BYTES} hex digits)")
    return key


def load(folder: Path, name: str) -> dict[str, Any]:
    """The config of process `name` (or ``router``) from a secrets folder, file paths made absolute.

    Raises :class:`SecretsError` naming the process and the file when it is missing or unreadable.
    """
    path = folder / f"{name}.json5"
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SecretsError(f"no credentials for process '{name}': {path} is missing (run fleet secrets)") from None
    except OSError as error:
        raise SecretsError(f"credentials of process '{name}' unreadable: {path}: {error.strerror}") from None
    try:
        data = json.loads("\n".join(line for line in text.splitlines() if not line.lstrip().startswith("//")))
    except ValueError:
        raise SecretsError(f"credentials of process '{name}': {path} is not a fleet secrets file") from None
    transport = data.get("transport", {})
    auth = transport.get("auth", {}).get("usrpwd", {})
    if "dictionary_file" in auth:
        auth["dictionary_file"] = str((folder / auth["dictionary_file"]).resolve())
    tls = transport.get("link", {}).get("tls", {})
    for field in ("listen_private_key", "listen_certificate", "root_ca_certificate"):
        if field in tls:
            tls[field] = str((folder / tls[field]).resolve())
    return data


_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_CACHING = re.compile(r"(?P<thread>ThreadId\(\d+\)).*caching permissions for `(?P<key>[^`]*)`")
_DENIED = re.compile(r"(?P<thread>ThreadId\(\d+\)).*Username\((?P<user>[^)]*)\).* is unauthorized to (?P<what>.+?) "
                     r"\((?P<flow>ingress|egress)\) on (?P<key>\S+)")
# a later message of the same kind on the same key: the cached verdict, naming the session by its id alone
_CACHED = re.compile(r"Using cached result: (?P<zid>[0-9a-f]+) is unauthorized to (?P<what>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)")
_SESSION = re.compile(r": (?P<zid>[0-9a-f]+) on \S*Username\((?P<user>[^)]*)\)")
_MESSAGES = ("Put", "Delete", "Query", "Reply")  # what a session sends; declarations (subscribers, tokens) are no message


def denials(log_lines: list[str]) -> dict[tuple[str, str, str], int]:
    """Messages a router's access control denied coming in, from its trace log (``fleet router --secrets``):
    ``{(user, message, key): count}``.

    The router also logs, when a key is first declared, its verdict for every
    message kind on it, in the same words; those evaluations (the lines right
    after "caching permissions for" that key) are not messages and are left out.
    """
    counts: dict[tuple[str, str, str], int] = {}
    caching: dict[str, str] = {}  # thread -> the key whose permissions it is caching
    users: dict[str, str] = {}  # session id -> user, from the lines that name both
    for raw in log_lines:
        line = _ANSI.sub("", raw)
        session = _SESSION.search(line)
        if session is not None:
            users[session.group("zid")] = session.group("user")
        cached = _CACHED.search(line)
        if cached is not None and "Username(" not in line:
            if cached.group("flow") == "ingress" and cached.group("what") in _MESSAGES and cached.group("zid") in users:
                what = (users[cached.group("zid")], cached.group("what"), cached.group("key"))
                counts[what] = counts.get(what, 0) + 1
            continue
        cache = _CACHING.search(line)
        if cache is not None:
            caching[cache.group("thread")] = cache.group("key")
            continue
        denied = _DENIED.search(line)
        if denied is None or denied.group("flow") != "ingress":
            continue
        thread, key = denied.group("thread"), denied.group("key")
        if "Using cached result" not in line and caching.get(thread) == key:
            continue  # an evaluation for the cache, not a message
        caching.pop(thread, None)
        what = (denied.group("user"), denied.group("what"), key)
        counts[what] = counts.get(what, 0) + 1
    return counts
