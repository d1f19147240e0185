"""Who may publish what: per-role credentials and the router's access-control list.

Every process of a team authenticates to the router with its own user name and password
(zenoh's ``transport/auth/usrpwd``), and the router's ``access_control`` (default *deny*)
lets each name publish, subscribe and declare liveliness only on the keys of its role:

=================  ==========================================  =================================
role (user name)   may publish                                 may subscribe to
=================  ==========================================  =================================
``coordinator``,   ``cmd/*``, ``diag``, own liveliness token   ``report/*``, ``control``,
``standby``                                                    ``diag``, liveliness, ``state``
                                                               queries
``world``          ``obs/*``, ``control``, ``state`` replies,  ``applied/*``, ``diag``,
                   own liveliness token                        liveliness
``agent-<name>``   ``report/<r>``, ``applied/<r>``, answers    ``obs/<r>``, ``cmd/<r>``,
                   on ``state/report/<r>`` and the liveliness  ``control``
                   token of each robot r it hosts
``observer``       nothing                                     everything under the prefix
=================  ==========================================  =================================

A session without credentials, or with a wrong password, is refused by the router before it
can send anything; a session with another role's credentials is refused by the ACL on every
key that role may not use. This module is pure (no zenoh import): it builds the
configurations as JSON documents, and :func:`write_secrets` writes them for a run, with
fresh random passwords, into a directory only its owner can read.
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import secrets
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from sdpteam import keys
from sdpteam.errors import InvalidInput

__all__ = [
    "COORDINATOR_USERS",
    "Credential",
    "agent_user",
    "access_control",
    "router_config",
    "client_config",
    "write_secrets",
    "write_tls",
    "SecretFiles",
]

#: User names that hold the coordinator's role: the primary and a standby.
COORDINATOR_USERS: tuple[str, ...] = ("coordinator", "standby")
WORLD_USER = "world"
OBSERVER_USER = "observer"
PASSWORDS_FILE = "passwords.txt"


@dataclass(frozen=True)
class Credential:
    """One process's user name and password (zenoh usrpwd)."""

    user: str
    password: str


_NAME_RE = re.compile(r"[A-Za-z0-9_.-]+")


def agent_user(name: str) -> str:
    """The user name of the agent process ``name``: ``"agent-r0"`` for a process hosting r0,
    ``"agent-r0..r7"`` for one hosting r0 to r7.

    Raises:
        InvalidInput: unless ``name`` is letters, digits, ``_``, ``.`` or ``-``.
    """
    if not isinstance(name, str) or _NAME_RE.fullmatch(name) is None:
        raise InvalidInput(f"invalid agent process name {name!r}: use letters, digits, '_', '.' or '-'")
    return f"agent-{name}"


def _rule(rid: str, messages: Sequence[str], key_exprs: Sequence[str], flow: str) -> dict:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": list(messages),
            "key_exprs": list(key_exprs)}


def access_control(agent_groups: Mapping[str, Sequence[str]], prefix: str = keys.DEFAULT_PREFIX) -> dict:
    """The router's ``access_control`` section (default deny) for a team.

    Args:
        agent_groups: agent process name -> the robot ids it hosts (one robot each for
            teams started by hand: ``{"r0": ["r0"], ...}``).
        prefix: the team's key prefix.

    Raises:
        InvalidInput: for a bad prefix, name or robot id, or a robot hosted twice.
    """
    P = keys.validate_prefix(prefix)
    seen: dict[str, str] = {}
    for name, robots in agent_groups.items():
        agent_user(name)
        if not robots:
            raise InvalidInput(f"agent process {name!r} hosts no robot")
        for r in robots:
            keys.validate_robot_id(r)
            if r in seen:
                raise InvalidInput(f"robot {r!r} is hosted by both agent processes {seen[r]!r} and {name!r}")
            seen[r] = name
    alive = f"{P}/alive/**"
    # every member of the team may watch liveliness (tokens flow out to it)
    rules = [
        _rule("watch-liveliness", ["declare_liveliness_subscriber", "liveliness_query"], [alive], "ingress"),
        _rule("see-liveliness", ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query", "reply"],
              [alive], "egress"),
        # a declared publisher sends only where it has heard of a subscriber: every member
        # may learn which keys are subscribed (nothing else flows with it)
        _rule("see-subscribers", ["declare_subscriber", "declare_queryable"], [f"{P}/**"], "egress"),
        _rule("coordinator-in", ["put"], [keys.commands_all(P), keys.diagnostics(P)], "ingress"),
        # coordinators hear each other's diagnostics: a newer term makes an older one step down
        _rule("coordinator-sub", ["declare_subscriber"], [keys.reports_all(P), keys.control(P), keys.diagnostics(P)],
              "ingress"),
        _rule("coordinator-out", ["put"], [keys.reports_all(P), keys.control(P), keys.diagnostics(P)], "egress"),
        _rule("coordinator-query", ["query"], [f"{P}/state/**"], "ingress"),
        _rule("coordinator-replies", ["reply"], [f"{P}/state/**"], "egress"),
        _rule("coordinator-token", ["liveliness_token"], [keys.alive_all("coordinator", P)], "ingress"),
        _rule("world-in", ["put"], [keys.observations_all(P), keys.control(P)], "ingress"),
        _rule("world-sub", ["declare_subscriber"], [keys.applied_all(P), keys.diagnostics(P)], "ingress"),
        _rule("world-out", ["put"], [keys.applied_all(P), keys.diagnostics(P)], "egress"),
        _rule("world-queryable", ["declare_queryable", "reply"], [f"{P}/state/world"], "ingress"),
        _rule("world-queries", ["query"], [f"{P}/state/world"], "egress"),
        _rule("world-token", ["liveliness_token"], [keys.alive("world", "main", P)], "ingress"),
        _rule("observer-sub", ["declare_subscriber"], [f"{P}/**"], "ingress"),
        _rule("observer-out", ["put"], [f"{P}/**"], "egress"),
        _rule("observer-query", ["query"], [f"{P}/state/**"], "ingress"),
        _rule("observer-replies", ["reply"], [f"{P}/state/**"], "egress"),
        _rule("agents-control", ["declare_subscriber"], [keys.control(P)], "ingress"),
        _rule("agents-control-out", ["put"], [keys.control(P)], "egress"),
    ]
    coord = {"id": "coordinators", "usernames": list(COORDINATOR_USERS)}
    subjects = [coord, {"id": "world", "usernames": [WORLD_USER]},
                {"id": "observer", "usernames": [OBSERVER_USER]}]
    everyone = [s["id"] for s in subjects]
    policies = [
        {"id": "coordinators", "subjects": ["coordinators"],
         "rules": ["coordinator-in", "coordinator-sub", "coordinator-out", "coordinator-query",
                   "coordinator-replies", "coordinator-token"]},
        {"id": "world", "subjects": ["world"],
         "rules": ["world-in", "world-sub", "world-out", "world-queryable", "world-queries", "world-token"]},
        {"id": "observer", "subjects": ["observer"],
         "rules": ["observer-sub", "observer-out", "observer-query", "observer-replies"]},
    ]
    agents = []
    for name, robots in agent_groups.items():
        sid = f"agent-{name}"
        agents.append(sid)
        subjects.append({"id": sid, "usernames": [agent_user(name)]})
        own = [f"agent-{name}-in", f"agent-{name}-sub", f"agent-{name}-out", f"agent-{name}-token",
               f"agent-{name}-state", f"agent-{name}-queries"]
        rules += [
            _rule(own[0], ["put"], [k for r in robots for k in (keys.report(r, P), keys.applied(r, P))], "ingress"),
            _rule(own[1], ["declare_subscriber"],
                  [k for r in robots for k in (keys.observation(r, P), keys.command(r, P))], "ingress"),
            _rule(own[2], ["put"], [k for r in robots for k in (keys.observation(r, P), keys.command(r, P))],
                  "egress"),
            _rule(own[3], ["liveliness_token"], [keys.alive("agent", r, P) for r in robots], "ingress"),
            _rule(own[4], ["declare_queryable", "reply"], [keys.state_report(r, P) for r in robots], "ingress"),
            # a query reaches a queryable under the asker's key expression (a wildcard):
            # receiving queries reveals nothing, answering is limited by own[4]
            _rule(own[5], ["query"], [f"{P}/state/report/**"], "egress"),
        ]
        policies.append({"id": sid, "subjects": [sid], "rules": own})
    if agents:
        policies.append({"id": "agents-control", "subjects": agents,
                         "rules": ["agents-control", "agents-control-out"]})
    policies.append({"id": "liveliness", "subjects": everyone + agents,
                     "rules": ["watch-liveliness", "see-liveliness", "see-subscribers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _base(mode: str, scouting: bool = False) -> dict:
    return {"mode": mode, "scouting": {"multicast": {"enabled": scouting}}}


def router_config(listen: Sequence[str], passwords_file: str | Path, acl: dict,
                  tls: dict | None = None) -> dict:
    """The router's zenoh configuration: listen endpoints, multicast scouting off, the
    password dictionary (``user:password`` lines), the ACL and, with ``tls`` (zenoh's
    ``transport/link/tls`` section), mutual TLS."""
    cfg = _base("router")
    cfg["listen"] = {"endpoints": list(listen)}
    cfg["scouting"]["delay"] = 0
    cfg["transport"] = {"auth": {"usrpwd": {"dictionary_file": str(passwords_file)}}}
    if tls is not None:
        cfg["transport"]["link"] = {"tls": tls}
    cfg["access_control"] = acl
    return cfg


def _host(endpoint: str) -> str:
    """The host of ``proto/host:port`` (IPv6 in brackets)."""
    addr = endpoint.split("/", 1)[1].rsplit(":", 1)[0]
    return addr.strip("[]")


def _openssl(cwd: Path, *args: str) -> None:
    try:
        subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, text=True)
    except FileNotFoundError:
        raise InvalidInput("mutual TLS needs the openssl command, which is not installed") from None
    except subprocess.CalledProcessError as exc:
        raise InvalidInput(f"openssl {args[0]} failed: {exc.stderr.strip()[:300]}") from None


def write_tls(directory: Path, users: Sequence[str], router_hosts: Sequence[str], days: int = 365) -> dict:
    """A private certificate authority and a certificate for the router (its names: every
    host the clients connect to) and one per user (common name: the user name), with EC
    P-256 keys, in ``directory`` (created 0700; keys 0600). Returns the paths:
    ``{"ca": ..., "router": (key, cert), user: (key, cert), ...}``.

    Raises:
        InvalidInput: when openssl is missing or fails.
    """
    d = Path(directory)
    d.mkdir(mode=0o700, exist_ok=True)
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    _openssl(d, "req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days),
             "-subj", "/CN=sdpteam team CA")
    out: dict = {"ca": d / "ca.pem"}
    sans = ",".join(("IP:" if _is_ip(h) else "DNS:") + h for h in dict.fromkeys(router_hosts))
    for name, usage, san in [("router", "serverAuth,clientAuth", sans), *((u, "clientAuth", None) for u in users)]:
        _openssl(d, "req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}")
        ext = d / f"{name}.ext"
        ext.write_text(f"basicConstraints=CA:FALSE\nextendedKeyUsage={usage}\n"
                       + (f"subjectAltName={san}\n" if san else ""))
        _openssl(d, "x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
                 "-CAcreateserial", "-out", f"{name}.pem", "-days", str(days), "-extfile", ext.name)
        (d / f"{name}.csr").unlink()
        ext.unlink()
        out[name] = (d / f"{name}.key", d / f"{name}.pem")
    for p in d.iterdir():
        os.chmod(p, 0o600 if p.suffix == ".key" else 0o644)
    return out


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def client_config(connect: Sequence[str], cred: Credential) -> dict:
    """A client's zenoh configuration: connect endpoints (waiting for the router, retrying
    every 0.25-1 s), multicast scouting off and its credentials."""
    cfg = _base("client")
    # wait for the router forever, and after it restarts reconnect within a second (zenoh's
    # own backoff grows to 4 s)
    cfg["connect"] = {"endpoints": list(connect), "timeout_ms": -1,
                      "retry": {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2.0}}
    cfg["transport"] = {"auth": {"usrpwd": {"user": cred.user, "password": cred.password}}}
    return cfg


@dataclass(frozen=True)
class SecretFiles:
    """Where :func:`write_secrets` put a team's configurations."""

    directory: Path
    router: Path
    clients: dict[str, Path]  # user name -> its client configuration

    def agent(self, name: str) -> Path:
        return self.clients[agent_user(name)]


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)


def write_secrets(directory: str | Path, agent_groups: Mapping[str, Sequence[str]], *,
                  connect: Sequence[str], listen: Sequence[str], prefix: str = keys.DEFAULT_PREFIX,
                  passwords_path: str | Path | None = None, replace: bool = False,
                  tls: bool = False) -> SecretFiles:
    """Write a team's zenoh configurations with fresh random passwords into ``directory``.

    Creates ``router.json5`` (with the ACL), ``passwords.txt`` (the router's dictionary),
    and one ``<user>.json5`` per client: ``coordinator``, ``standby``, ``world``,
    ``observer`` and ``agent-<name>`` for each agent process. The directory is created with
    mode 0700 and every file with 0600. Never commit it.

    Args:
        directory: where to write (created; must not already hold a ``router.json5``).
        agent_groups: agent process name -> robot ids it hosts.
        connect: the router endpoints clients connect to (e.g. ``["tcp/10.0.0.1:7447"]``).
        listen: the endpoints the router listens on (e.g. ``["tcp/0.0.0.0:7447"]``).
        prefix: the team's key prefix.
        passwords_path: the dictionary's path as the router will see it (default: its path
            here; give e.g. ``/secrets/passwords.txt`` when the router runs in a container).
        replace: overwrite secrets already in ``directory`` (fresh passwords; the old ones
            stop working at the router's next start).
        tls: also mutual TLS (every endpoint must be ``tls/``): a private CA and
            certificates for the router and every user in ``directory/tls`` (:func:`write_tls`);
            traffic is then encrypted and only holders of a team certificate can connect.

    Raises:
        InvalidInput: for bad names, endpoints or prefix, or a directory already holding secrets.
    """
    connect = keys.validate_endpoints(connect, "connect")
    listen = keys.validate_endpoints(listen, "listen")
    if not connect or not listen:
        raise InvalidInput("write_secrets needs at least one connect and one listen endpoint")
    if tls:
        plain = [ep for ep in [*connect, *listen] if not ep.startswith("tls/")]
        if plain:
            raise InvalidInput(f"with mutual TLS every endpoint must be tls/..., got {plain[0]!r}")
    acl = access_control(agent_groups, prefix)
    d = Path(directory)
    if (d / "router.json5").exists() and not replace:
        raise InvalidInput(f"{d}: already holds a team's secrets; choose another directory "
                           "(or replace them)")
    d.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(d, 0o700)
    users = [*COORDINATOR_USERS, WORLD_USER, OBSERVER_USER, *(agent_user(n) for n in agent_groups)]
    creds = {u: Credential(u, secrets.token_urlsafe(24)) for u in users}
    _write_private(d / PASSWORDS_FILE, "".join(f"{c.user}:{c.password}\n" for c in creds.values()))
    pw_path = passwords_path if passwords_path is not None else (d / PASSWORDS_FILE).resolve()
    certs = write_tls(d / "tls", users, [_host(ep) for ep in connect]) if tls else None
    router_tls = client_tls = None
    if certs:
        ca = str(certs["ca"].resolve())
        key, cert = (str(p.resolve()) for p in certs["router"])
        router_tls = {"root_ca_certificate": ca, "listen_private_key": key, "listen_certificate": cert,
                      "enable_mtls": True}
    router = d / "router.json5"
    _write_private(router, json.dumps(router_config(listen, pw_path, acl, router_tls), indent=2) + "\n")
    clients = {}
    for u, c in creds.items():
        cfg = client_config(connect, c)
        if certs:
            key, cert = (str(p.resolve()) for p in certs[u])
            cfg["transport"]["link"] = {"tls": {"root_ca_certificate": ca, "connect_private_key": key,
                                                "connect_certificate": cert, "enable_mtls": True,
                                                "verify_name_on_connect": True}}
        clients[u] = d / f"{u}.json5"
        _write_private(clients[u], json.dumps(cfg, indent=2) + "\n")
    return SecretFiles(d, router, clients)
