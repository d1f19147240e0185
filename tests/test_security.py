"""sdpteam.security: credentials and the router's ACL, checked over real zenoh on 127.0.0.1.

The matrix test tries every role on every key of the protocol and watches, as an observer,
what arrives. Waiting is on a marker: after its forbidden messages a session sends one it
may send, and since one session's messages arrive in order, the marker's arrival means every
earlier message that was going to arrive has.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import stat
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
import zenoh

from sdpteam import keys
from sdpteam.cli import build_parser
from sdpteam.errors import InvalidInput, SdpteamError
from sdpteam.security import COORDINATOR_USERS, access_control, agent_user, write_secrets, write_tls
from sdpteam.zsession import add_common_args, config_from_args, free_port, load_config, open_session, run_router

REPO = Path(__file__).resolve().parents[1]
TIMEOUT_S = 10.0
ROBOTS = {"r0": ["r0"], "r1..r2": ["r1", "r2"]}


# ----------------------------------------------------------------------------- pure parts

def test_acl_denies_by_default_and_names_every_role():
    acl = access_control(ROBOTS, "team")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    users = {u for s in acl["subjects"] for u in s["usernames"]}
    assert users == {*COORDINATOR_USERS, "world", "observer", "agent-r0", "agent-r1..r2"}
    rules = {r["id"]: r for r in acl["rules"]}
    assert len(rules) == len(acl["rules"])  # ids unique
    subjects = {s["id"] for s in acl["subjects"]}
    for p in acl["policies"]:
        assert set(p["rules"]) <= set(rules) and set(p["subjects"]) <= subjects, p["id"]
    assert all(r["permission"] == "allow" for r in acl["rules"])
    # every key lies under the team's prefix
    assert all(k.startswith("team/") for r in acl["rules"] for k in r["key_exprs"])
    # an agent process may publish only its own robots' reports and applied records
    puts = sorted(k for p in acl["policies"] if p["subjects"] == ["agent-r1..r2"]
                  for rid in p["rules"] if rules[rid]["flows"] == ["ingress"] and rules[rid]["messages"] == ["put"]
                  for k in rules[rid]["key_exprs"])
    assert puts == ["team/applied/r1", "team/applied/r2", "team/report/r1", "team/report/r2"]


@pytest.mark.parametrize("groups, match", [
    ({"r0": ["r0"], "x": ["r0"]}, "hosted by both agent processes 'r0' and 'x'"),
    ({"r0": []}, "hosts no robot"),
    ({"r 0": ["r0"]}, "invalid agent process name 'r 0'"),
    ({"r0": ["r/0"]}, "invalid robot id 'r/0'"),
])
def test_acl_refuses_bad_groups(groups, match):
    with pytest.raises(InvalidInput, match=match):
        access_control(groups)


def test_acl_refuses_a_wildcard_prefix():
    with pytest.raises(InvalidInput, match="invalid key prefix"):
        access_control(ROBOTS, "team/*")


def test_secrets_are_private_fresh_and_complete(tmp_path):
    ep = "tcp/127.0.0.1:7447"
    a = write_secrets(tmp_path / "a", ROBOTS, connect=[ep], listen=[ep])
    b = write_secrets(tmp_path / "b", ROBOTS, connect=[ep], listen=[ep])
    assert stat.S_IMODE((tmp_path / "a").stat().st_mode) == 0o700
    files = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert files == sorted(["router.json5", "passwords.txt", "coordinator.json5", "standby.json5",
                            "world.json5", "observer.json5", "agent-r0.json5", "agent-r1..r2.json5"])
    for p in (tmp_path / "a").iterdir():
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, p.name
    pw_a = dict(line.split(":", 1) for line in (tmp_path / "a" / "passwords.txt").read_text().split())
    pw_b = dict(line.split(":", 1) for line in (tmp_path / "b" / "passwords.txt").read_text().split())
    assert set(pw_a) == set(a.clients) and all(len(v) >= 32 for v in pw_a.values())
    assert not set(pw_a.values()) & set(pw_b.values())  # fresh per call
    assert len(set(pw_a.values())) == len(pw_a)
    for user, path in a.clients.items():
        cfg = json.loads(path.read_text())
        assert cfg["transport"]["auth"]["usrpwd"] == {"user": user, "password": pw_a[user]}
        assert cfg["mode"] == "client" and cfg["scouting"]["multicast"]["enabled"] is False
        load_config(path)  # zenoh accepts it
    router = json.loads(a.router.read_text())
    assert router["transport"]["auth"]["usrpwd"]["dictionary_file"] == str((tmp_path / "a" / "passwords.txt").resolve())
    assert router["access_control"] == access_control(ROBOTS)
    load_config(a.router)
    with pytest.raises(InvalidInput, match="already holds a team's secrets"):
        write_secrets(tmp_path / "a", ROBOTS, connect=[ep], listen=[ep])
    c = write_secrets(tmp_path / "a", ROBOTS, connect=[ep], listen=[ep], replace=True)
    assert c.router == a.router and (tmp_path / "a" / "passwords.txt").read_text().split() != \
        [f"{u}:{p}" for u, p in pw_a.items()]


@pytest.mark.parametrize("kwargs, match", [
    ({"connect": "tcp/127.0.0.1:7447", "listen": ["tcp/127.0.0.1:7447"]}, "connect must be a list"),
    ({"connect": ["127.0.0.1:7447"], "listen": ["tcp/127.0.0.1:7447"]}, "invalid connect endpoint"),
    ({"connect": ["tcp/127.0.0.1:7447"], "listen": []}, "at least one connect and one listen"),
])
def test_secrets_refuse_bad_endpoints(tmp_path, kwargs, match):
    with pytest.raises(InvalidInput, match=match):
        write_secrets(tmp_path / "s", ROBOTS, **kwargs)
    assert not (tmp_path / "s").exists()


def test_compose_secrets_service_writes_the_files_the_services_read(tmp_path):
    """docker-compose.yml's `secrets` command, run here with its --out moved: it writes the
    file every other service names, and the router's dictionary where the router sees it."""
    doc = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    argv = list(doc["services"]["secrets"]["command"][1:])
    out = argv.index("--out") + 1
    argv[out] = str(tmp_path / "team")
    args = build_parser().parse_args(argv)
    assert args.func(args) == 0
    for name, svc in doc["services"].items():
        cmd = svc.get("command", [])
        for flag in ("--config", "-c"):
            if flag in cmd:
                path = cmd[cmd.index(flag) + 1]
                assert path.startswith("/secrets/team/"), (name, path)
                assert (tmp_path / "team" / path.removeprefix("/secrets/team/")).is_file(), (name, path)


def test_config_flag_and_environment(tmp_path, monkeypatch):
    ep = "tcp/127.0.0.1:7447"
    s = write_secrets(tmp_path / "s", ROBOTS, connect=[ep], listen=[ep])
    parser = add_common_args(argparse.ArgumentParser())
    cfg = config_from_args(parser.parse_args(["--config", str(s.clients["world"])]), "client")
    assert json.loads(cfg.get_json("transport/auth/usrpwd/user")) == "world"
    # --connect replaces the file's endpoints
    cfg = config_from_args(parser.parse_args(["--config", str(s.clients["world"]), "--connect", "tcp/10.0.0.9:1"]),
                           "client")
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/10.0.0.9:1"]
    monkeypatch.setenv("ZENOH_CONFIG", str(s.clients["observer"]))
    cfg = config_from_args(parser.parse_args([]), "client")
    assert json.loads(cfg.get_json("transport/auth/usrpwd/user")) == "observer"
    with pytest.raises(InvalidInput, match="cannot run as a router"):
        config_from_args(parser.parse_args(["--config", str(s.clients["world"])]), "router")
    with pytest.raises(InvalidInput, match="no such file"):
        config_from_args(parser.parse_args(["--config", str(tmp_path / "nope.json5")]), "client")
    (tmp_path / "bad.json5").write_text("{ mode: 'client', connect: ")
    with pytest.raises(InvalidInput, match="bad.json5"):
        config_from_args(parser.parse_args(["--config", str(tmp_path / "bad.json5")]), "client")


# ----------------------------------------------------------------------- over real zenoh

@pytest.fixture(params=["tcp", "tls"])
def team(tmp_path, request) -> Iterator[dict]:
    """A router with the ACL for ROBOTS in a thread, and a session per role; over TCP with
    user/password, and over mutual TLS as well."""
    with running_team(tmp_path, request.param) as t:
        yield t


@pytest.fixture
def tls_team(tmp_path) -> Iterator[dict]:
    with running_team(tmp_path, "tls") as t:
        yield t


@contextlib.contextmanager
def running_team(tmp_path, proto: str) -> Iterator[dict]:
    ep = f"{proto}/127.0.0.1:{free_port()}"
    files = write_secrets(tmp_path / "s", ROBOTS, connect=[ep], listen=[ep], tls=proto == "tls")
    stop, ready = threading.Event(), threading.Event()
    errors: list[BaseException] = []

    def run() -> None:
        try:
            run_router(stop_event=stop, ready=ready, config=load_config(files.router))
        except BaseException as exc:
            errors.append(exc)
            ready.set()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert ready.wait(TIMEOUT_S) and not errors, errors
    sessions = {u: open_session(load_config(p)) for u, p in files.clients.items()}
    # a second observer watches: a session's own puts reach its own subscribers locally
    sessions["watch"] = open_session(load_config(files.clients["observer"]))
    try:
        yield {"files": files, "sessions": sessions, "endpoint": ep}
    finally:
        for s in sessions.values():
            s.close()
        stop.set()
        thread.join(TIMEOUT_S)


class Seen:
    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self.cond = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self.cond.notify_all()

    def until_seen(self, session: zenoh.Session, key: str) -> None:
        """Put pings from ``session`` on ``key`` until one arrives: the subscription is in place."""
        for i in range(int(TIMEOUT_S / 0.05)):
            ping = (key, f"ping {i}".encode())
            session.put(*ping)
            with self.cond:
                if self.cond.wait_for(lambda: ping in self.items, 0.05):
                    self.items.clear()
                    return
        raise AssertionError(f"no ping on {key} arrived")

    def wait_for(self, item: tuple[str, bytes]) -> list[tuple[str, bytes]]:
        with self.cond:
            assert self.cond.wait_for(lambda: item in self.items, TIMEOUT_S), (item, self.items)
            return list(self.items)


P = keys.DEFAULT_PREFIX
EVERY_KEY = [keys.observation("r0"), keys.observation("r1"), keys.report("r0"), keys.report("r1"),
             keys.command("r0"), keys.command("r2"), keys.applied("r0"), keys.applied("r2"),
             keys.diagnostics(), keys.control(), f"{P}/state/world", "other/cmd/r0"]
ALLOWED = {
    "coordinator": {keys.command("r0"), keys.command("r2"), keys.diagnostics()},
    "standby": {keys.command("r0"), keys.command("r2"), keys.diagnostics()},
    "world": {keys.observation("r0"), keys.observation("r1"), keys.control()},
    "agent-r0": {keys.report("r0"), keys.applied("r0")},
    "agent-r1..r2": {keys.report("r1"), keys.applied("r2")},
    "observer": set(),
}


@pytest.mark.parametrize("user", sorted(ALLOWED))
def test_each_role_publishes_only_its_own_keys(team, user):
    watch = Seen()
    subs = [team["sessions"]["watch"].declare_subscriber(f"{P}/**", watch)]
    s = team["sessions"][user]
    marker_session = team["sessions"]["coordinator"] if user == "observer" else s
    marker_key = keys.diagnostics() if user == "observer" else sorted(ALLOWED[user])[0]
    watch.until_seen(marker_session, marker_key)
    for k in EVERY_KEY:
        s.put(k, b"forged " + user.encode())
    marker_session.put(marker_key, b"marker")
    got = {k for k, v in watch.wait_for((marker_key, b"marker")) if v != b"marker"}
    assert got == ALLOWED[user], (user, sorted(got))
    for sub in subs:
        sub.undeclare()


def test_an_agent_cannot_listen_to_another_robots_commands(team):
    spy = Seen()
    own = Seen()
    s = team["sessions"]["agent-r0"]
    subs = [s.declare_subscriber(keys.command("r2"), spy), s.declare_subscriber(keys.command("r0"), own)]
    coordinator = team["sessions"]["coordinator"]
    # both declarations went out in order: once the second is in place the first was decided
    own.until_seen(coordinator, keys.command("r0"))
    coordinator.put(keys.command("r2"), b"for r2")
    coordinator.put(keys.command("r0"), b"for r0")
    own.wait_for((keys.command("r0"), b"for r0"))
    assert spy.items == []
    for sub in subs:
        sub.undeclare()


def test_liveliness_tokens_only_for_ones_own_name(team):
    seen: list[str] = []
    cond = threading.Condition()

    def cb(sample: zenoh.Sample) -> None:
        with cond:
            seen.append(str(sample.key_expr))
            cond.notify_all()

    s = team["sessions"]["agent-r0"]
    forged = [s.liveliness().declare_token(keys.alive("agent", "r1", P)),
              s.liveliness().declare_token(keys.alive("coordinator", "main", P)),
              s.liveliness().declare_token(keys.alive("world", "main", P))]
    own = s.liveliness().declare_token(keys.alive("agent", "r0", P))
    # subscribed after the tokens, with history: the router answers with every token it
    # holds, forged ones included had it taken them
    sub = team["sessions"]["watch"].liveliness().declare_subscriber(f"{P}/alive/**", cb, history=True)
    with cond:
        assert cond.wait_for(lambda: keys.alive("agent", "r0", P) in seen, TIMEOUT_S)
    assert seen == [keys.alive("agent", "r0", P)]
    for t in (*forged, own):
        t.undeclare()
    sub.undeclare()


@pytest.mark.parametrize("how", ["anonymous", "wrong password", "unknown user"])
def test_a_session_without_valid_credentials_is_refused(team, tmp_path, how):
    cfg = json.loads(team["files"].clients["agent-r0"].read_text())
    cfg["connect"]["timeout_ms"] = 1500
    if how == "anonymous":
        del cfg["transport"]
    elif how == "wrong password":
        cfg["transport"]["auth"]["usrpwd"]["password"] += "x"
    else:
        cfg["transport"]["auth"]["usrpwd"]["user"] = "agent-r9"
    path = tmp_path / "stranger.json5"
    path.write_text(json.dumps(cfg))
    with pytest.raises(SdpteamError, match="cannot open zenoh session"):
        open_session(load_config(path))


def _tls_client(team, tmp_path, **tls) -> Path:
    cfg = json.loads(team["files"].clients["agent-r0"].read_text())
    cfg["connect"]["timeout_ms"] = 1500
    cfg["transport"]["link"]["tls"].update(tls)
    for k in [k for k, v in tls.items() if v is None]:
        del cfg["transport"]["link"]["tls"][k]
    path = tmp_path / "tls-stranger.json5"
    path.write_text(json.dumps(cfg))
    return path


def test_over_tls_a_session_without_a_team_certificate_is_refused(tls_team, tmp_path):
    team = tls_team
    # the right password, but no client certificate
    with pytest.raises(SdpteamError, match="cannot open zenoh session"):
        open_session(load_config(_tls_client(team, tmp_path, connect_private_key=None, connect_certificate=None)))
    # a certificate of another authority, named like a team member
    other = write_tls(tmp_path / "other", ["agent-r0"], ["127.0.0.1"])
    key, cert = other["agent-r0"]
    with pytest.raises(SdpteamError, match="cannot open zenoh session"):
        open_session(load_config(_tls_client(team, tmp_path, connect_private_key=str(key),
                                             connect_certificate=str(cert))))
    # and the team's own certificate opens it
    open_session(load_config(_tls_client(team, tmp_path))).close()


def test_tls_secrets_need_tls_endpoints(tmp_path):
    with pytest.raises(InvalidInput, match="every endpoint must be tls/"):
        write_secrets(tmp_path / "s", ROBOTS, connect=["tcp/127.0.0.1:7447"], listen=["tls/127.0.0.1:7447"],
                      tls=True)


def test_tls_certificates_name_their_users_and_the_router_its_hosts(tmp_path):
    files = write_secrets(tmp_path / "s", ROBOTS, connect=["tls/10.0.0.5:7447", "tls/router.example:7447"],
                          listen=["tls/0.0.0.0:7447"], tls=True)
    d = tmp_path / "s" / "tls"
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in d.glob("*.key"))
    import subprocess
    text = subprocess.run(["openssl", "x509", "-in", str(d / "router.pem"), "-noout", "-text"],
                          capture_output=True, text=True, check=True).stdout
    assert "IP Address:10.0.0.5" in text and "DNS:router.example" in text
    for user, path in files.clients.items():
        tls = json.loads(path.read_text())["transport"]["link"]["tls"]
        subj = subprocess.run(["openssl", "x509", "-in", tls["connect_certificate"], "-noout", "-subject"],
                              capture_output=True, text=True, check=True).stdout
        assert subj.strip().endswith(f"CN = {user}"), (user, subj)
        assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True


@pytest.mark.integration
def test_sdpteam_run_over_mutual_tls(tmp_path):
    import subprocess
    import sys
    from .team import tiny_scenario
    scen = tiny_scenario(tmp_path, epochs=30)
    r = subprocess.run([sys.executable, "-m", "sdpteam", "run", str(scen), "--out", str(tmp_path / "run"), "--tls"],
                       capture_output=True, text=True, timeout=300)
    # the tiny team's goal is 30 m away: 30 epochs end 'unfinished' (exit code 4)
    assert r.returncode == 4, r.stderr[-2000:]
    assert "router on tls/127.0.0.1:" in r.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["completed"] is True and summary["collisions"] == 0 and summary["certified_fraction"] == 1.0


def test_agent_user_names():
    assert agent_user("r0") == "agent-r0" and agent_user("r0..r7") == "agent-r0..r7"
    with pytest.raises(InvalidInput, match="invalid agent process name"):
        agent_user("r0:x")
