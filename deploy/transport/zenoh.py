"""The Zenoh transport: the Protocols of zenav.common.types over the key expressions of zenav.common.keys.

The bookkeeping (sequence numbers, rates, credits, validation) is transport/base.py's; this module
only moves frames. Components take an already-open `zenoh.Session`; each process opens it once,
with `open_session(make_config(...))`. The rules the Zenoh Python API imposes (docs/DESIGN.md,
"Zenoh") are kept here:

- no Zenoh call and no blocking inside a callback: every subscriber and queryable uses a
  FifoChannel (or a RingChannel where only the newest sample matters) drained by its own thread;
- BLOCK congestion control for transitions, episodes, weights and credits, so nothing is dropped
  silently (a full queue slows the sender down instead);
- multicast scouting off, explicit endpoints.

Every component's `close()` undeclares its entities and joins its threads with a timeout, and
closing the session ends the threads too, so a process never hangs on exit.
"""

from __future__ import annotations

import json
import logging
import queue
import re
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import zenoh

from zenav.common import keys
from zenav.common.types import WeightsMessage
from zenav.deploy.transport.base import (ENV_AUTH, LEARNER_ID, BaseCreditPublisher, BaseTransitionSink, BaseTransitionStream,
                                         BaseWeightPublisher, BaseWeightSource, StreamItem)

log = logging.getLogger(__name__)

MODES = ("peer", "client", "router")
DEFAULT_PORT = 7447
DEFAULT_ROUTER_LISTEN = [f"tcp/0.0.0.0:{DEFAULT_PORT}"]
"""Where `zenav router` listens when given neither --listen nor a config file."""
JOIN_TIMEOUT_S = 2.0
"""How long close() waits for a drain thread."""


# ---------------------------------------------------------------- configuration


def make_config(mode: str | None = "peer", listen: Iterable[str] = (), connect: Iterable[str] = (),
                config_file: str | Path | None = None, multicast: bool = False) -> zenoh.Config:
    """A session config: the JSON5 file (if any), then what the arguments name, applied with insert_json5.

    The file's mode and endpoints are what the session uses unless an argument names them: a
    `mode` of None keeps the file's mode (peer without a file), non-empty `listen` / `connect`
    replace the file's endpoints. A peer or client listens nowhere unless asked (by `listen` or
    by the file's own `listen` section): Zenoh's default would open a TCP listener on a random
    port on every interface. A router without a file or `listen` listens on tcp/0.0.0.0:7447.
    Multicast scouting is turned off unless `multicast` is True: endpoints are always explicit
    (docs/DESIGN.md, "Zenoh").
    """
    if mode is not None and mode not in MODES:
        raise ValueError(f"zenoh mode must be one of {', '.join(MODES)}, got {mode!r}")
    listen, connect = list(listen), list(connect)
    file_listens = False
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ValueError(f"{path}: no such Zenoh config file")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as err:  # zenoh raises its own error type with the parser's message
            raise ValueError(f"{path}: not a valid Zenoh config: {err}") from None
        file_listens = bool(re.search(r"^\s*\"?listen\"?\s*:", path.read_text(), re.M))
    else:
        config = zenoh.Config()
    if mode is not None:
        config.insert_json5("mode", json.dumps(mode))
    effective_mode = json.loads(config.get_json("mode"))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    elif not file_listens:
        config.insert_json5("listen/endpoints", json.dumps(list(DEFAULT_ROUTER_LISTEN) if effective_mode == "router" else []))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    config.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    return config


def listen_endpoints(config: zenoh.Config) -> list[str]:
    """The endpoints a session opened with `config` listens on (what the router logs)."""
    endpoints = json.loads(config.get_json("listen/endpoints"))
    if isinstance(endpoints, dict):  # per-mode form {"router": [...], "peer": [...]}
        endpoints = endpoints.get(json.loads(config.get_json("mode")), [])
    return list(endpoints)


def open_session(config: zenoh.Config, role: str, endpoints: list[str]) -> zenoh.Session | None:
    """zenoh.open(config), or None with one clear log line when it fails (a port in use, a bad endpoint)."""
    try:
        return zenoh.open(config)
    except zenoh.ZError as err:
        log.error("%s: cannot open a Zenoh session on %s: %s", role, endpoints, err)
        return None


# ---------------------------------------------------------------- drain threads


class ChannelDrainer:
    """A daemon thread running `handle(item)` for each item of a Zenoh channel until it closes."""

    def __init__(self, name: str, entity: Any, handle: Callable[[Any], None]) -> None:
        self.entity = entity
        self._handler = entity.handler  # iterate the handler, not the entity: undeclare stays possible
        self._handle = handle
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        try:
            for item in self._handler:
                try:
                    self._handle(item)
                except Exception:  # one bad item never stops the stream
                    log.exception("%s: error handling a message", self._thread.name)
        except zenoh.ZError:
            pass  # channel closed: entity undeclared or session closed

    def stop(self) -> None:
        try:
            self.entity.undeclare()
        except Exception:  # already undeclared, or the session is closed
            pass
        if threading.current_thread() is not self._thread:
            self._thread.join(JOIN_TIMEOUT_S)


def _undeclare(*entities: Any) -> None:
    for entity in entities:
        try:
            entity.undeclare()
        except Exception:  # already gone with the session
            pass


# ---------------------------------------------------------------- actor side


class ZenohTransitionSink(BaseTransitionSink):
    """TransitionSink over Zenoh: transitions and episodes published with BLOCK congestion control
    on the actor's own keys; credits arrive on the run's credits key."""

    def __init__(self, session: zenoh.Session, run: str, actor_id: str, initial_credit: int | None = None,
                 auth: Any = ENV_AUTH, **limits: Any) -> None:
        super().__init__(run, actor_id, initial_credit, auth=auth, **limits)
        block = zenoh.CongestionControl.BLOCK
        self._publishers = {
            "transitions": session.declare_publisher(keys.transitions(run, actor_id), congestion_control=block),
            "episodes": session.declare_publisher(keys.episodes(run, actor_id), congestion_control=block),
        }
        credits_sub = session.declare_subscriber(keys.credits(run), zenoh.handlers.FifoChannel(64))
        self._credits = ChannelDrainer(f"credits-{actor_id}", credits_sub,
                                 lambda sample: self.on_credits_frame(sample.payload.to_bytes()))

    def _send(self, kind: str, frame: bytes) -> None:
        self._publishers[kind].put(frame)

    def learner_matched(self) -> bool:
        """True once a learner's subscriber matches this actor's transitions key (a put would arrive)."""
        return bool(self._publishers["transitions"].matching_status.matching)

    def close(self) -> None:
        super().close()
        self._credits.stop()
        _undeclare(*self._publishers.values())


class ZenohWeightSource(BaseWeightSource):
    """WeightSource over Zenoh: `fetch` queries the learner's weights queryable (retrying while no
    learner answers), then a subscriber with a one-slot ring keeps only the newest weights for
    `latest()`."""

    def __init__(self, session: zenoh.Session, run: str, retry_interval: float = 0.5, auth: Any = ENV_AUTH,
                 **limits: Any) -> None:
        super().__init__(run, auth=auth, **limits)
        self.session = session
        self.retry_interval = retry_interval
        self._key = keys.weights(run)
        self._sub = session.declare_subscriber(self._key, zenoh.handlers.RingChannel(1))  # only the newest matters
        self._ring = self._sub.handler

    def fetch(self, timeout: float) -> WeightsMessage | None:
        deadline = time.monotonic() + timeout
        next_log = 0.0
        while True:
            msg = self.latest()  # published while we were asking?
            if msg is not None:
                return msg
            remaining = deadline - time.monotonic()
            for reply in self.session.get(self._key, timeout=max(0.1, min(remaining, 2.0))):
                if reply.ok is not None:
                    msg = self._accept(reply.ok.payload.to_bytes(), force=True)
                    if msg is not None:
                        return msg
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                log.warning("no learner answered on %s within %.1f s", self._key, timeout)
                return None
            if time.monotonic() >= next_log:
                log.info("waiting for a learner to answer on %s (%.0f s left)", self._key, remaining)
                next_log = time.monotonic() + 10.0
            time.sleep(min(self.retry_interval, remaining))

    def latest(self) -> WeightsMessage | None:
        newest = None
        while (sample := self._ring.try_recv()) is not None:
            msg = self._accept(sample.payload.to_bytes(), force=False)
            newest = msg or newest
        return newest

    def close(self) -> None:
        _undeclare(self._sub)


# ---------------------------------------------------------------- learner side


class ZenohTransitionStream(BaseTransitionStream):
    """TransitionStream over Zenoh: FifoChannel subscribers on every actor's transitions and episodes,
    each drained by its own thread that decodes and validates into a bounded, thread-safe queue.
    When the queue is full the drain threads wait, the channel fills, and BLOCK publishers slow down.
    """

    def __init__(self, session: zenoh.Session, run: str, max_queued: int = 4096, channel_capacity: int = 1024,
                 auth: Any = ENV_AUTH, **limits: Any) -> None:
        """`auth` and `limits` (max_frame_bytes, max_frame_rows, max_seq_jump, max_senders,
        sender_timeout_s) are BaseTransitionStream's."""
        super().__init__(run, auth=auth, **limits)
        self._queue: queue.Queue[StreamItem] = queue.Queue(maxsize=max_queued)
        self._closed = threading.Event()
        self.lost_at_close: dict[str, int] = {}
        """Transitions per sender decoded while the stream closed that found the queue full (not queued)."""
        self._drainers = [
            ChannelDrainer(f"ingest-{kind}", session.declare_subscriber(key, zenoh.handlers.FifoChannel(channel_capacity)),
                     lambda sample, kind=kind: self._on_sample(sample, kind))
            for kind, key in (("transitions", keys.transitions_all(run)), ("episodes", keys.episodes_all(run)))
        ]

    def _on_sample(self, sample: zenoh.Sample, kind: str) -> None:
        for item in self._accept(sample.payload.to_bytes(), keys.last_chunk(str(sample.key_expr)), kind):
            self._put(item)

    def _put(self, item: StreamItem) -> None:
        while not self._closed.is_set():
            try:
                self._queue.put(item, timeout=0.2)
                return
            except queue.Full:
                continue
        # closing: a frame already counted by its sender's stats still goes in, for the closer's last drain
        # to count as unprocessed; only a full queue loses it, and then it is counted here instead
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            sender, _, payload = item
            self.lost_at_close[sender] = self.lost_at_close.get(sender, 0) + int(getattr(payload, "size", 0))

    def drain(self, max_items: int | None = None, timeout: float = 0.0) -> list[StreamItem]:
        """Items validated since the last call; waits up to `timeout` seconds for the first one."""
        items: list[StreamItem] = []
        try:
            if timeout > 0:
                items.append(self._queue.get(timeout=timeout))
            while max_items is None or len(items) < max_items:
                items.append(self._queue.get_nowait())
        except queue.Empty:
            pass
        return items

    def close(self) -> None:
        self._closed.set()
        for drainer in self._drainers:
            drainer.stop()


class ZenohWeightPublisher(BaseWeightPublisher):
    """WeightPublisher over Zenoh: each publish is put with BLOCK and kept for the queryable that
    answers late joiners with the latest weights."""

    def __init__(self, session: zenoh.Session, run: str, sender: str = LEARNER_ID, auth: Any = ENV_AUTH) -> None:
        super().__init__(run, sender, auth=auth)
        self._key = keys.weights(run)
        self._latest: bytes | None = None
        self._lock = threading.Lock()
        self._pub = session.declare_publisher(self._key, congestion_control=zenoh.CongestionControl.BLOCK)
        queryable = session.declare_queryable(self._key, zenoh.handlers.FifoChannel(64))
        self._server = ChannelDrainer("weights-queryable", queryable, self._on_query)

    def _send(self, frame: bytes) -> None:
        with self._lock:
            self._latest = frame
        self._pub.put(frame)

    def _on_query(self, query: zenoh.Query) -> None:
        with query:  # dropping the query finalises it, so a querier never waits for its timeout
            with self._lock:
                latest = self._latest
            if latest is not None:
                query.reply(self._key, latest)

    def close(self) -> None:
        self._server.stop()
        _undeclare(self._pub)


class ZenohCreditPublisher(BaseCreditPublisher):
    """CreditPublisher over Zenoh: the merged allowances put with BLOCK on the run's credits key."""

    def __init__(self, session: zenoh.Session, run: str, sender: str = LEARNER_ID, auth: Any = ENV_AUTH) -> None:
        super().__init__(run, sender, auth=auth)
        self._pub = session.declare_publisher(keys.credits(run), congestion_control=zenoh.CongestionControl.BLOCK)

    def _send(self, frame: bytes) -> None:
        self._pub.put(frame)

    def close(self) -> None:
        _undeclare(self._pub)


class AnnouncingCredits:
    """A thread-safe CreditPublisher that also sends the merged allowances (maybe none) once a second
    while nothing else went out.

    An actor rebases its credit count on the first credits frame of a new learner process
    (CreditGate's epoch). The Learner only publishes credits after it has received transitions,
    so without this an actor that used up the allowance of a previous learner (before a restart
    or `--resume`) and the new learner would wait for each other forever.
    """

    def __init__(self, inner: Any, every_s: float = 1.0) -> None:
        self.inner = inner
        self.every_s = every_s
        self._lock = threading.Lock()
        self._last = -float("inf")

    def publish_credits(self, credits: dict[str, int]) -> None:
        with self._lock:
            self.inner.publish_credits(credits)
            self._last = time.monotonic()

    def forget(self, actors: Any) -> None:
        """Stop naming actors the learner no longer tracks (BaseCreditPublisher.forget)."""
        with self._lock:
            forget = getattr(self.inner, "forget", None)
            if forget is not None:
                forget(actors)

    def announce_until(self, stop: Any) -> None:
        """Run on a thread: the keep-alive sends, until `stop` is set."""
        while not stop.wait(self.every_s / 2):
            with self._lock:
                if time.monotonic() - self._last >= self.every_s:
                    self.inner.publish_credits({})
                    self._last = time.monotonic()

    def close(self) -> None:
        with self._lock:
            self.inner.close()
