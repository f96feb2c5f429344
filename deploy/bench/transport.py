"""`zenav bench transport`: Zenoh throughput and weight latency on loopback.

For 1, 2 and 4 actor processes (spawn start method, one session each) this measures:

- transitions/s: every actor publishes TransitionBatches of `batch_size` through a
  ZenohTransitionSink for `seconds`; the learner side's ZenohTransitionStream decodes and validates
  them into arrays, and the rate is what `drain` handed out between the first and the last arrival
  (target >= 100 000 transitions/s);
- weights latency: the learner publishes a paper-sized (~2 MB) WeightsMessage `weight_rounds`
  times; each actor decodes it and reports now - the frame's send time. A round's latency is the
  slowest actor's; the record holds the median round (target <= 20 ms).

- weight fan-out: the same ~2 MB message to 8 and 16 lightweight subscriber processes (a session
  and a subscriber that decodes, nothing else), all peers of the learner's session; a round's
  latency is the last subscriber's receive time minus the send time (what one broadcast costs
  when a learner feeds that many actors directly, docs/SCALING.md).

Everything stays on 127.0.0.1 with multicast scouting off.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import socket
import statistics
import threading
import time
from typing import Any

import numpy as np

from zenav.deploy.bench.provenance import stamp
from zenav.common import codec, keys
from zenav.common.types import ACT_DIM, OBS_DIM, TransitionBatch, WeightsMessage

RUN = "bench"
ACTOR_COUNTS = (1, 2, 4)
FANOUT_COUNTS = (8, 16)
TRANSITIONS_TARGET = 100_000
LATENCY_TARGET_MS = 20.0
PAPER_HIDDEN = (800, 600)
"""Paper §3.4, Table 1: hidden layers of the actor network."""


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _batch(size: int) -> TransitionBatch:
    rng = np.random.default_rng(0)
    return TransitionBatch(
        obs=rng.random((size, OBS_DIM), dtype=np.float32),
        actions=rng.uniform(-1, 1, (size, ACT_DIM)).astype(np.float32),
        rewards=rng.random(size, dtype=np.float32),
        next_obs=rng.random((size, OBS_DIM), dtype=np.float32),
        terminations=np.zeros(size, bool),
        truncations=np.zeros(size, bool),
    )


def paper_weights(version: int) -> WeightsMessage:
    """An actor network of the paper's size: 25 -> 800 -> 600 -> 2 x 2 (SAC mean and log-std), ~2 MB."""
    sizes = (OBS_DIM, *PAPER_HIDDEN, 2 * ACT_DIM)
    rng = np.random.default_rng(version)
    state = {}
    for layer, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        state[f"fc{layer}.weight"] = rng.standard_normal((fan_out, fan_in), dtype=np.float32)
        state[f"fc{layer}.bias"] = np.zeros(fan_out, np.float32)
    return WeightsMessage(version, state, {"algo": "sac", "hidden": list(PAPER_HIDDEN)})


def _actor_main(endpoint: str, actor_id: str, seconds: float, batch_size: int, weight_rounds: int,
                start: Any, results: Any) -> None:
    """One actor process: publish transitions for `seconds`, then time the weights it receives."""
    import zenoh

    from zenav.deploy.transport.zenoh import ZenohTransitionSink, make_config

    with zenoh.open(make_config("peer", connect=[endpoint])) as session:
        sink = ZenohTransitionSink(session, RUN, actor_id)
        weights_sub = session.declare_subscriber(keys.weights(RUN), zenoh.handlers.FifoChannel(16))
        latencies: queue.Queue[tuple[int, float]] = queue.Queue()

        def receive_weights() -> None:  # blocking recv on its own thread, never in a callback
            try:
                for sample in weights_sub.handler:
                    frame = codec.decode(sample.payload.to_bytes(), RUN)
                    latencies.put((frame.seq, time.time() - frame.meta["time"]))
            except zenoh.ZError:
                pass

        threading.Thread(target=receive_weights, daemon=True).start()
        deadline = time.monotonic() + 20
        while not sink.learner_matched() and time.monotonic() < deadline:
            time.sleep(0.01)
        results.put(("ready", actor_id, None))
        start.wait(60)
        batch, sent = _batch(batch_size), 0
        stop_at = time.monotonic() + seconds
        while time.monotonic() < stop_at:
            sink.publish_transitions(batch, policy_version=0)
            sent += batch_size
        results.put(("sent", actor_id, sent))
        for _ in range(weight_rounds):
            try:
                results.put(("weights", actor_id, latencies.get(timeout=10)))
            except queue.Empty:
                break
        results.put(("done", actor_id, None))
        weights_sub.undeclare()
        sink.close()


def measure(actors: int, seconds: float = 3.0, batch_size: int = 128, weight_rounds: int = 9) -> dict[str, Any]:
    """One record: transitions/s from `actors` processes and the ~2 MB weights latency to them."""
    import zenoh

    from zenav.deploy.transport.zenoh import ZenohTransitionStream, ZenohWeightPublisher, make_config

    ctx = mp.get_context("spawn")  # docs/DESIGN.md, "Zenoh": never fork a process that may hold a session
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    start, results = ctx.Event(), ctx.Queue()
    with zenoh.open(make_config("peer", listen=[endpoint])) as session:
        stream = ZenohTransitionStream(session, RUN)
        weights = ZenohWeightPublisher(session, RUN)
        procs = [ctx.Process(target=_actor_main, args=(endpoint, f"actor-{i}", seconds, batch_size, weight_rounds,
                                                       start, results), daemon=True) for i in range(actors)]
        for proc in procs:
            proc.start()
        try:
            _expect(results, "ready", actors, timeout=60)
            start.set()
            received, first, last = 0, None, None
            sent: dict[str, int] = {}
            hard_stop = time.monotonic() + seconds + 30
            while time.monotonic() < hard_stop:
                items = stream.drain(timeout=0.05)
                if items:
                    now = time.perf_counter()
                    first = first if first is not None else now
                    last = now
                    received += sum(item.size for _, _, item in items)
                while True:
                    try:
                        tag, actor_id, value = results.get_nowait()
                    except queue.Empty:
                        break
                    if tag == "sent":
                        sent[actor_id] = value
                if len(sent) == actors and received >= sum(sent.values()):
                    break
            rate = received / (last - first) if first is not None and last > first else 0.0

            time.sleep(0.3)  # weights subscribers are declared; let the declarations settle
            rounds: dict[int, list[float]] = {}
            for version in range(weight_rounds):
                weights.publish(paper_weights(version))
                time.sleep(0.15)
            done = 0
            deadline = time.monotonic() + 30
            while done < actors and time.monotonic() < deadline:
                try:
                    tag, _, value = results.get(timeout=1.0)
                except queue.Empty:
                    continue
                if tag == "weights":
                    rounds.setdefault(value[0], []).append(value[1] * 1e3)
                elif tag == "done":
                    done += 1
            slowest = [max(lat) for lat in rounds.values() if len(lat) == actors]
            counters = stream.counters()
        finally:
            for proc in procs:
                proc.join(10)
                if proc.is_alive():
                    proc.kill()
            stream.close()
            weights.close()
    return {
        "actors": actors,
        "batch_size": batch_size,
        "transitions_received": received,
        "transitions_per_s": round(rate, 1),
        "missing_frames": sum(c["missing"] for c in counters.values()),
        "bad_frames": sum(sum(c["frames_bad"].values()) for c in counters.values()),
        "weights_bytes": len(codec.encode_weights(RUN, "learner", 0, paper_weights(0))),
        "weights_rounds": len(slowest),
        "weights_latency_ms": round(statistics.median(slowest), 2) if slowest else None,
        "weights_latency_max_ms": round(max(slowest), 2) if slowest else None,
        "meets_targets": bool(rate >= TRANSITIONS_TARGET and slowest and statistics.median(slowest) <= LATENCY_TARGET_MS),
    }


def _subscriber_main(endpoint: str, sub_id: str, rounds: int, results: Any) -> None:
    """A lightweight weights subscriber: decode each message, report its latency (receive - send time)."""
    import zenoh

    from zenav.deploy.transport.zenoh import make_config

    with zenoh.open(make_config("peer", connect=[endpoint])) as session:
        sub = session.declare_subscriber(keys.weights(RUN), zenoh.handlers.FifoChannel(16))
        results.put(("ready", sub_id, None))
        for _ in range(rounds):
            try:
                sample = sub.handler.recv()
            except zenoh.ZError:
                break
            frame = codec.decode(sample.payload.to_bytes(), RUN)
            results.put(("weights", sub_id, (frame.seq, time.time() - frame.meta["time"])))
        results.put(("done", sub_id, None))
        sub.undeclare()


def measure_fanout(subscribers: int, rounds: int = 9, gap_s: float = 0.5) -> dict[str, Any]:
    """One record: latency of a ~2 MB weights broadcast to `subscribers` processes (median and max round)."""
    import zenoh

    from zenav.deploy.transport.zenoh import ZenohWeightPublisher, make_config

    ctx = mp.get_context("spawn")
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    results = ctx.Queue()
    with zenoh.open(make_config("peer", listen=[endpoint])) as session:
        weights = ZenohWeightPublisher(session, RUN)
        procs = [ctx.Process(target=_subscriber_main, args=(endpoint, f"sub-{i}", rounds, results), daemon=True)
                 for i in range(subscribers)]
        for proc in procs:
            proc.start()
        try:
            _expect(results, "ready", subscribers, timeout=120)
            time.sleep(1.0)  # let every subscriber's declaration reach the publisher
            for version in range(rounds):
                weights.publish(paper_weights(version))
                time.sleep(gap_s)
            rounds_seen: dict[int, list[float]] = {}
            done, deadline = 0, time.monotonic() + 60
            while done < subscribers and time.monotonic() < deadline:
                try:
                    tag, _, value = results.get(timeout=1.0)
                except queue.Empty:
                    continue
                if tag == "weights":
                    rounds_seen.setdefault(value[0], []).append(value[1] * 1e3)
                elif tag == "done":
                    done += 1
        finally:
            for proc in procs:
                proc.join(10)
                if proc.is_alive():
                    proc.kill()
            weights.close()
    complete = [lat for lat in rounds_seen.values() if len(lat) == subscribers]
    slowest = [max(lat) for lat in complete]
    return {
        "kind": "fanout", "subscribers": subscribers, "rounds": len(slowest), "rounds_sent": rounds,
        "weights_bytes": len(codec.encode_weights(RUN, "learner", 0, paper_weights(0))),
        "latency_last_ms": round(statistics.median(slowest), 2) if slowest else None,
        "latency_last_max_ms": round(max(slowest), 2) if slowest else None,
        "latency_median_subscriber_ms": round(statistics.median(statistics.median(lat) for lat in complete), 2) if complete else None,
    }


def _expect(results: Any, tag: str, count: int, timeout: float) -> None:
    deadline, seen = time.monotonic() + timeout, 0
    while seen < count:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise RuntimeError(f"only {seen} of {count} actor processes reported {tag!r} within {timeout:.0f} s")
        try:
            got, _, _ = results.get(timeout=remaining)
        except queue.Empty:
            continue
        seen += got == tag


def run(json_out: bool = False) -> list[dict[str, Any]]:
    """Measure 1, 2 and 4 actors; print a table (or, with json_out, a JSON list) and return the records."""
    records = [measure(actors) for actors in ACTOR_COUNTS]
    fanout = [measure_fanout(count) for count in FANOUT_COUNTS]
    records += fanout
    stamp(records)
    if json_out:
        import json

        print(json.dumps(records, indent=2))
    else:
        from rich.console import Console
        from rich.table import Table

        table = Table(title="zenoh transport, loopback",
                      caption=f"targets: >= {TRANSITIONS_TARGET:,} transitions/s, <= {LATENCY_TARGET_MS:g} ms median for ~2 MB weights")
        for column in ("actors", "transitions/s", "missing", "bad", "weights MB", "weights ms", "max ms", "ok"):
            table.add_column(column, justify="right")
        for r in records[: len(ACTOR_COUNTS)]:
            table.add_row(str(r["actors"]), f"{r['transitions_per_s']:,.0f}", str(r["missing_frames"]), str(r["bad_frames"]),
                          f"{r['weights_bytes'] / 1e6:.2f}", f"{r['weights_latency_ms']}", f"{r['weights_latency_max_ms']}",
                          "yes" if r["meets_targets"] else "no")
        Console().print(table)
        fan = Table(title="weights fan-out, ~2 MB to N subscriber processes (peers of the learner)")
        for column in ("subscribers", "rounds", "last subscriber, median ms", "max ms", "median subscriber ms"):
            fan.add_column(column, justify="right")
        for r in fanout:
            fan.add_row(str(r["subscribers"]), f"{r['rounds']}/{r['rounds_sent']}", str(r["latency_last_ms"]),
                        str(r["latency_last_max_ms"]), str(r["latency_median_subscriber_ms"]))
        Console().print(fan)
    return records


if __name__ == "__main__":
    import sys

    run(json_out="--json" in sys.argv)
