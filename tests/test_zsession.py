"""sdpteam.zsession over real zenoh on tcp/127.0.0.1 with multicast scouting off.

Synchronisation is on events (subscriber callbacks, matching status, liveliness), never on
fixed sleeps. Every wait has a timeout so a broken transport fails the test instead of
hanging it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from sdpteam import keys, messages
from sdpteam.errors import InvalidInput, SdpteamError
from sdpteam.zsession import (
    DEFAULT_ENDPOINT,
    add_common_args,
    config_from_args,
    free_port,
    make_config,
    open_session,
    run_router,
)

TIMEOUT_S = 5.0
REPO = Path(__file__).resolve().parents[1]


class RouterThread:
    """``run_router`` in a daemon thread, stopped through its event."""

    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.stop = threading.Event()
        self.ready = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="router", daemon=True)

    def _run(self) -> None:
        try:
            run_router([self.endpoint], self.stop, ready=self.ready)
        except BaseException as exc:  # reported by the test, never swallowed
            self.error = exc
            self.ready.set()

    def start(self) -> RouterThread:
        self.thread.start()
        assert self.ready.wait(TIMEOUT_S), "router did not start"
        assert self.error is None, self.error
        return self

    def close(self) -> None:
        self.stop.set()
        self.thread.join(TIMEOUT_S)
        assert not self.thread.is_alive(), "router did not stop"
        assert self.error is None, self.error


@pytest.fixture
def router() -> Iterator[RouterThread]:
    r = RouterThread(f"tcp/127.0.0.1:{free_port()}").start()
    try:
        yield r
    finally:
        r.close()


def client_config(endpoint: str, **kwargs: object) -> zenoh.Config:
    return make_config("client", connect=[endpoint], scouting_multicast=False, **kwargs)


def _json(config: zenoh.Config, key: str) -> object:
    return json.loads(config.get_json(key))


def test_make_config_sets_the_common_flags() -> None:
    cfg = make_config("client", connect=["tcp/127.0.0.1:7000"], listen=["tcp/127.0.0.1:0"])
    assert _json(cfg, "mode") == "client"
    assert _json(cfg, "connect/endpoints") == ["tcp/127.0.0.1:7000"]
    assert _json(cfg, "connect/timeout_ms") == -1
    assert _json(cfg, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _json(cfg, "scouting/multicast/enabled") is False
    cfg = make_config("client", connect=["tcp/127.0.0.1:7000"], connect_timeout_ms=0,
                      connect_retry_ms=50)
    assert _json(cfg, "connect/timeout_ms") == 0
    assert _json(cfg, "connect/retry")["period_max_ms"] == 50


@pytest.mark.parametrize("kwargs", [
    {"mode": "broker", "connect": [DEFAULT_ENDPOINT]},
    {"mode": "client"},  # nowhere to go
    {"mode": "client", "connect": DEFAULT_ENDPOINT},  # a string, not a list
    {"mode": "client", "connect": ["127.0.0.1:7447"]},  # no protocol
    {"mode": "client", "connect": [DEFAULT_ENDPOINT], "connect_timeout_ms": -2},
    {"mode": "client", "connect": [DEFAULT_ENDPOINT], "connect_retry_ms": 0},
])
def test_make_config_rejects_bad_flags(kwargs: dict[str, object]) -> None:
    with pytest.raises(InvalidInput):
        make_config(**kwargs)  # type: ignore[arg-type]


def test_common_args() -> None:
    parser = add_common_args(argparse.ArgumentParser())
    args = parser.parse_args([])
    assert args.prefix == keys.DEFAULT_PREFIX
    assert _json(config_from_args(args, "client"), "connect/endpoints") == [DEFAULT_ENDPOINT]
    router_cfg = config_from_args(args, "router")
    assert _json(router_cfg, "listen/endpoints") == [DEFAULT_ENDPOINT]
    assert _json(router_cfg, "connect/endpoints") == []
    args = parser.parse_args(["--connect", "tcp/10.0.0.1:7447", "--connect", "tcp/10.0.0.2:7447",
                              "--listen", "tcp/127.0.0.1:0", "--prefix", "team/b"])
    cfg = config_from_args(args, "peer")
    assert _json(cfg, "connect/endpoints") == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert _json(cfg, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    with pytest.raises(InvalidInput):
        config_from_args(parser.parse_args(["--prefix", "a/*"]), "client")


def test_client_fails_at_once_without_router_when_timeout_is_zero() -> None:
    with pytest.raises(SdpteamError, match="cannot open zenoh session"):
        open_session(client_config(f"tcp/127.0.0.1:{free_port()}", connect_timeout_ms=0))


def test_put_subscribe_and_liveliness_through_router(router: RouterThread) -> None:
    key = keys.command("r1")
    sent = messages.Command(robot="r1", epoch=1, seq=1, t=0.1, velocity=(0.5, 0.0), window_start=0.1,
                            window_end=0.2,
                            turn_rate=0.0, certified=True, status="optimal")
    with open_session(client_config(router.endpoint)) as a, \
            open_session(client_config(router.endpoint)) as b:
        assert a.info.routers_zid() and b.info.routers_zid()

        # pub/sub: wait until the publisher sees the subscriber, then put once.
        received: list[messages.Command] = []
        got = threading.Event()

        def on_sample(sample: zenoh.Sample) -> None:
            received.append(messages.decode(sample.payload.to_bytes(), expect=messages.Command))
            got.set()

        matched = threading.Event()
        with b.declare_subscriber(keys.commands_all(), on_sample), \
                a.declare_publisher(key) as pub:
            with pub.declare_matching_listener(
                    lambda status: status.matching and matched.set()):
                if pub.matching_status.matching:
                    matched.set()
                assert matched.wait(TIMEOUT_S), "publisher never matched the subscriber"
                pub.put(messages.encode(sent))
                assert got.wait(TIMEOUT_S), "sample not received"
        assert received == [sent]

        # liveliness: b watches every token; a declares then undeclares one.
        token_key = keys.alive("agent", "r1")
        appeared, vanished = threading.Event(), threading.Event()
        seen: list[tuple[str, zenoh.SampleKind]] = []

        def on_token(sample: zenoh.Sample) -> None:
            seen.append((str(sample.key_expr), sample.kind))
            (appeared if sample.kind == zenoh.SampleKind.PUT else vanished).set()

        with b.liveliness().declare_subscriber(keys.alive_all(), on_token, history=True):
            token = a.liveliness().declare_token(token_key)
            assert appeared.wait(TIMEOUT_S), "token not seen"
            # a liveliness query can be answered before the router's token table has the
            # token, even after the subscriber saw it (measured once with the other core
            # busy): ask again until it is answered or TIMEOUT_S is over
            deadline = time.monotonic() + TIMEOUT_S
            while True:
                replies = list(b.liveliness().get(keys.alive_all("agent"), timeout=1.0))
                answered = [str(r.ok.key_expr) for r in replies if r.ok is not None]
                if answered or time.monotonic() > deadline:
                    break
            assert answered == [token_key]
            token.undeclare()
            assert vanished.wait(TIMEOUT_S), "token undeclaration not seen"
        # a subscriber with history can hear a token declared just after it twice, from its
        # history query and live (seen once in CI with both cores busy): a repeated PUT is the
        # same state; what matters is that it appeared, then vanished, and nothing else
        states = [x for i, x in enumerate(seen) if i == 0 or x != seen[i - 1]]
        assert states == [(token_key, zenoh.SampleKind.PUT), (token_key, zenoh.SampleKind.DELETE)]


def test_client_opened_before_router_connects_when_it_starts() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    box: dict[str, object] = {}
    opened = threading.Event()

    def open_client() -> None:
        try:
            box["session"] = open_session(client_config(endpoint, connect_retry_ms=50))
        except BaseException as exc:
            box["error"] = exc
        opened.set()

    opener = threading.Thread(target=open_client, name="early-client", daemon=True)
    opener.start()
    # Not a synchronisation sleep: a bounded check that the client is still waiting.
    assert not opened.wait(0.3), f"client did not wait for the router: {box}"
    r = RouterThread(endpoint).start()
    try:
        assert opened.wait(TIMEOUT_S), "client never connected to the late router"
        assert "error" not in box, box.get("error")
        session = box["session"]
        assert isinstance(session, zenoh.Session)
        with session:
            assert session.info.routers_zid(), "client open but not connected to a router"
    finally:
        opener.join(TIMEOUT_S)
        r.close()


def test_router_process_stops_on_sigterm() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    code = ("import logging, sys; from sdpteam.zsession import run_router; "
            "logging.basicConfig(level=logging.INFO); run_router([sys.argv[1]], None)")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", code, endpoint], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # The router is up once a client waiting for it (timeout -1) opens.
        box: dict[str, object] = {}
        opened = threading.Event()

        def open_client() -> None:
            try:
                box["session"] = open_session(client_config(endpoint, connect_retry_ms=50))
            finally:
                opened.set()

        threading.Thread(target=open_client, daemon=True).start()
        assert opened.wait(10.0), "router subprocess never accepted a client"
        session = box["session"]
        assert isinstance(session, zenoh.Session)
        session.close()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=TIMEOUT_S)
        assert proc.returncode == 0, err
        assert "received SIGTERM" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
