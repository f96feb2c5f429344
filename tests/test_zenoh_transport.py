"""The Zenoh transport on loopback: two sessions per test (multicast scouting off, explicit
endpoints, a random free port), every wait bounded."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from zenav.common import keys  # noqa: E402
from zenav.common.types import ACT_DIM, OBS_DIM, TransitionBatch, WeightsMessage  # noqa: E402
from zenav.deploy.transport.status import MembershipWatcher, StatusServer, declare_alive, query_status  # noqa: E402
from zenav.deploy.transport.zenoh import (  # noqa: E402
    ZenohTransitionSink,
    ZenohTransitionStream,
    ZenohWeightPublisher,
    ZenohWeightSource,
    make_config,
)

pytestmark = pytest.mark.timeout(60)
RUN = "ztest"
CONFIGS = Path(__file__).resolve().parents[1] / "deploy" / "zenoh_configs"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """(learner, actor): the learner listens on 127.0.0.1:<free port>, the actor connects to it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config("peer", listen=[endpoint])) as learner:
        with zenoh.open(make_config("peer", connect=[endpoint])) as actor:
            yield learner, actor


def wait_for(predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def make_batch(n: int, seed: int = 0) -> TransitionBatch:
    rng = np.random.default_rng(seed)
    return TransitionBatch(
        obs=rng.random((n, OBS_DIM), dtype=np.float32),
        actions=rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32),
        rewards=rng.random(n, dtype=np.float32),
        next_obs=rng.random((n, OBS_DIM), dtype=np.float32),
        terminations=rng.random(n) < 0.1,
        truncations=rng.random(n) < 0.1,
    )


def make_weights(version: int) -> WeightsMessage:
    state = {"fc1.weight": np.full((64, OBS_DIM), version, np.float32), "fc1.bias": np.zeros(64, np.float32)}
    return WeightsMessage(version, state, {"algo": "sac", "hidden": [64]})


def test_frames_decoded_while_the_stream_closes_are_counted_unprocessed_not_lost(sessions) -> None:
    """The stopped learner's accounting (sent = received + unprocessed_at_stop): a frame whose drain
    thread had counted it but not yet queued it when close() began still reaches the close's last
    drain, and one that finds the queue full is counted as lost there (before, it vanished: a
    loopback system test once saw 2 064 rows counted against 2 048 accounted for)."""
    from zenav.deploy.roles.processes import _unprocessed_rows

    learner, _ = sessions
    stream = ZenohTransitionStream(learner, RUN, max_queued=2)
    item = ("actor-x", 1, make_batch(16))
    stream._put(item)  # queued while open
    stream._closed.set()  # close() has begun ...
    stream._put(item)  # ... a frame counted just before it still goes in while there is room
    stream._put(item)  # ... and one that finds no room is counted, not dropped silently
    assert stream.lost_at_close == {"actor-x": 16}
    assert _unprocessed_rows(stream) == {"actor-x": 48}


def test_liveliness_join_and_leave(sessions) -> None:
    learner, actor = sessions
    early = declare_alive(actor, RUN, "actor", "early")
    watcher = MembershipWatcher(learner, RUN)
    try:
        assert watcher.wait_until(lambda members: ("actor", "early") in members, 5.0)  # history
        late = declare_alive(actor, RUN, "actor", "late")
        assert watcher.wait_until(lambda members: ("actor", "late") in members, 5.0)
        assert watcher.alive_ids("actor") == {"early", "late"}
        late.undeclare()
        assert watcher.wait_until(lambda members: ("actor", "late") not in members, 5.0)
        assert watcher.alive() == {("actor", "early")}
    finally:
        early.undeclare()
        watcher.close()


def test_status_round_trip(sessions) -> None:
    learner, actor = sessions
    server = StatusServer(learner, RUN, lambda: {"updates": 42, "actors": ["a0"]})
    try:
        status = None
        deadline = time.monotonic() + 5.0
        while status is None and time.monotonic() < deadline:
            status = query_status(actor, RUN, timeout=1.0)
        assert status == {"updates": 42, "actors": ["a0"]}
    finally:
        server.close()
    assert query_status(actor, "no-such-run", timeout=0.3) is None


def test_make_config_rejects_bad_input(tmp_path) -> None:
    with pytest.raises(ValueError, match="mode"):
        make_config("satellite")
    with pytest.raises(ValueError, match="no such"):
        make_config("peer", config_file=tmp_path / "missing.json5")
    conf_file = tmp_path / "c.json5"
    conf_file.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"] } }')
    config = make_config("peer", listen=["tcp/127.0.0.1:2"], config_file=conf_file)
    assert '"peer"' in config.get_json("mode")
    assert "127.0.0.1:1" in config.get_json("connect/endpoints")
    assert "127.0.0.1:2" in config.get_json("listen/endpoints")
    assert config.get_json("scouting/multicast/enabled") == "false"


def test_close_does_not_hang() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    started = time.monotonic()
    with zenoh.open(make_config("peer", listen=[endpoint])) as session:
        ZenohTransitionStream(session, RUN)  # never closed explicitly: the session's close ends its threads
        ZenohWeightPublisher(session, RUN)
        MembershipWatcher(session, RUN)
        StatusServer(session, RUN, dict)
    assert time.monotonic() - started < 10.0


@pytest.mark.parametrize("name", ["peer", "client", "router", "secure-example"])
def test_shipped_configs_parse(name: str) -> None:
    path = CONFIGS / f"{name}.json5"
    mode = {"peer": "peer", "client": "client"}.get(name, "router")
    config = make_config(mode, config_file=path)
    assert config.get_json("scouting/multicast/enabled") == "false"


def test_secure_example_acl_over_tcp(tmp_path) -> None:
    """The example's passwords and access control, with TLS swapped for tcp (no certificates here)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    credentials = tmp_path / "credentials.txt"
    credentials.write_text("learner:lpw\nactor:apw\noperator:opw\n")
    router_config = make_config("router", listen=[endpoint], config_file=CONFIGS / "secure-example.json5")
    router_config.insert_json5("transport/link/protocols", '["tcp"]')
    router_config.insert_json5("transport/link/tls", "{}")
    router_config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(credentials)))

    def client(user: str, password: str) -> zenoh.Config:
        config = make_config("client", connect=[endpoint])
        config.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
        return config

    with zenoh.open(router_config), zenoh.open(client("learner", "lpw")) as learner, \
            zenoh.open(client("actor", "apw")) as actor, zenoh.open(client("operator", "opw")) as operator:
        stream = ZenohTransitionStream(learner, RUN)
        weights = ZenohWeightPublisher(learner, RUN)
        status = StatusServer(learner, RUN, lambda: {"ok": True})
        spy = learner.declare_subscriber(keys.weights(RUN), zenoh.handlers.FifoChannel(8))
        weights.publish(make_weights(1))
        sink = ZenohTransitionSink(actor, RUN, "a0")
        source = ZenohWeightSource(actor, RUN)
        try:
            msg = source.fetch(timeout=5.0)  # actors may query weights
            assert msg is not None and msg.version == 1
            assert wait_for(lambda: bool(stream.drain() or sink.publish_transitions(make_batch(4), 1)), 5.0)
            actor.put(keys.weights(RUN), b"forged weights")  # actors may not publish weights
            operator_status = None
            deadline = time.monotonic() + 5.0
            while operator_status is None and time.monotonic() < deadline:
                operator_status = query_status(operator, RUN, timeout=1.0)
            assert operator_status == {"ok": True}  # operators may ask for the status
            assert query_status(actor, RUN, timeout=0.5) is None  # actors may not
            seen = []
            while (sample := spy.handler.try_recv()) is not None:  # the learner's own publish arrives locally
                seen.append(sample.payload.to_bytes())
            assert b"forged weights" not in seen
        finally:
            for component in (sink, source, stream, weights, status):
                component.close()
        with pytest.raises(zenoh.ZError):
            zenoh.open(client("actor", "wrong password"))


def test_a_config_file_keeps_its_mode_and_endpoints_unless_a_flag_names_them() -> None:
    from zenav.deploy.transport.zenoh import listen_endpoints

    client = make_config(None, config_file=CONFIGS / "client.json5")
    assert json.loads(client.get_json("mode")) == "client"  # not forced to peer
    assert json.loads(client.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]  # the file's endpoint
    assert listen_endpoints(client) == []  # a client listens nowhere: no listener the user did not ask for
    moved = make_config(None, connect=["tcp/10.0.0.5:7447"], config_file=CONFIGS / "client.json5")
    assert json.loads(moved.get_json("connect/endpoints")) == ["tcp/10.0.0.5:7447"]  # a flag overrides what it names
    assert json.loads(moved.get_json("mode")) == "client"
    assert listen_endpoints(make_config(None, config_file=CONFIGS / "secure-example.json5")) == ["tls/0.0.0.0:7447"]
    assert listen_endpoints(make_config("router")) == ["tcp/0.0.0.0:7447"]
    assert listen_endpoints(make_config("peer")) == []


def test_a_client_from_a_config_file_reaches_a_router_from_a_config_file(tmp_path) -> None:
    """The router recipe: `zenav router --zenoh-config router.json5`, clients with only the file's endpoint."""
    port = free_port()
    router_file = tmp_path / "router.json5"
    router_file.write_text((CONFIGS / "router.json5").read_text().replace("7447", str(port)))
    client_file = tmp_path / "client.json5"
    client_file.write_text((CONFIGS / "client.json5").read_text().replace("7447", str(port)))
    with zenoh.open(make_config("router", config_file=router_file)), \
            zenoh.open(make_config(None, config_file=client_file)) as learner, \
            zenoh.open(make_config(None, config_file=client_file)) as actor:
        server = StatusServer(learner, RUN, lambda: {"via": "router"})
        try:
            assert wait_for(lambda: query_status(actor, RUN, timeout=0.5) == {"via": "router"}, 10.0)
        finally:
            server.close()
