"""The process entry points: one learner, one actor, a router. Each opens exactly one Zenoh session.

This is where the roles meet Zenoh: the components are built by roles/build.py and take the
transport ends in their constructors; the comments say what each connection carries. Every
process closes its session on exit, handles SIGTERM/SIGINT by stopping cleanly, and never hangs
at exit. Each main takes one typed config (picklable, so `multiprocessing` spawns it as is).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zenav.actors.actor import ActorConfig
from zenav.common.types import WeightsMessage
from zenav.deploy.roles.signals import StopRequested, setup_logging, stop_on_signals, watch_stop

log = logging.getLogger("zenav")

EXIT_OK, EXIT_ERROR, EXIT_DIVERGED, EXIT_NO_LEARNER = 0, 1, 3, 4


@dataclass
class ZenohEndpoints:
    """How a process joins the run's Zenoh network."""

    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    config_file: str | None = None
    """A Zenoh JSON5 config (TLS, credentials, ACL); its mode and endpoints hold unless named here."""
    mode: str | None = None
    """peer | client | router; None: the config file's (peer without one)."""

    def session_config(self) -> Any:
        from zenav.deploy.transport.zenoh import make_config

        return make_config(self.mode, self.listen, self.connect, self.config_file)

    def where(self) -> list[str] | str:
        """Where the session listens or connects, for log lines (the config file's endpoints when no flag names any)."""
        return self.listen or self.connect or (f"the endpoints of {self.config_file}" if self.config_file else [])


@dataclass
class LearnerProcessConfig:
    run: dict[str, Any]
    """The RunConfig as a dict (config.json's content)."""
    run_dir: str
    zenoh: ZenohEndpoints = field(default_factory=ZenohEndpoints)
    console_level: int = logging.INFO


@dataclass
class ActorProcessConfig:
    run: str
    """The run name (the key prefix zenav/<run>/...)."""
    actor: ActorConfig
    zenoh: ZenohEndpoints = field(default_factory=ZenohEndpoints)
    threads: int = 1
    """BLAS threads for the local policy's numpy matrix products (0: numpy's default, one per core)."""
    log_file: str | None = None
    console_level: int = logging.INFO


class _AnnotatingPublisher:
    """Adds the run's env settings to every weights message (so remote actors need no config)."""

    def __init__(self, inner: Any, extra_meta: dict[str, Any]) -> None:
        self.inner = inner
        self.extra_meta = extra_meta

    def publish(self, msg: WeightsMessage) -> None:
        self.inner.publish(WeightsMessage(msg.version, msg.state, {**msg.meta, **self.extra_meta}))

    def close(self) -> None:
        self.inner.close()


def learner_main(pcfg: LearnerProcessConfig, stop: Any = None) -> int:
    """The learner process: ingest over Zenoh, updates, weights, credits, status, checkpoints."""
    from zenav.common.config import from_dict
    from zenav.deploy.roles.build import build_learner, env_meta, prepare_torch
    from zenav.deploy.roles.results import write_final_status
    from zenav.deploy.runconfig import RunConfig
    from zenav.deploy.transport.status import MembershipWatcher, StatusServer, declare_alive
    from zenav.deploy.transport.zenoh import (AnnouncingCredits, ZenohCreditPublisher, ZenohTransitionStream,
                                              ZenohWeightPublisher, open_session)
    from zenav.learner.algorithms import DivergenceError
    from zenav.learner.checkpoint import CheckpointError
    from zenav.common.types import StopReason

    cfg = from_dict(RunConfig, pcfg.run, "run config")
    out = Path(pcfg.run_dir)
    setup_logging(out / "logs" / "learner.log", console_level=pcfg.console_level)
    stop = stop if stop is not None else threading.Event()
    stop_on_signals(stop)
    watch_stop(stop)
    algo_cfg = cfg.algo_config()
    prepare_torch(algo_cfg.threads or (1 if cfg.two_core else 0), learner_device=algo_cfg.device)
    session = open_session(pcfg.zenoh.session_config(), "learner", pcfg.zenoh.where())
    if session is None:
        return EXIT_ERROR
    with session:
        stream = ZenohTransitionStream(session, cfg.name)  # actors' transitions and episodes -> ingest threads
        weights = _AnnotatingPublisher(ZenohWeightPublisher(session, cfg.name), env_meta(cfg))  # weights -> actors (+ queryable)
        credits = AnnouncingCredits(ZenohCreditPublisher(session, cfg.name))  # flow control -> actors, at least once a second
        members = MembershipWatcher(session, cfg.name)  # liveliness: who joined, who left
        token = declare_alive(session, cfg.name, "learner", "learner")
        try:
            parts = build_learner(cfg, out, stream, weights, credits)
        except Exception:  # a bad setting: into learner.log, where the supervisor looks
            log.exception("learner: cannot start")
            for part in (stream, weights, credits, members):
                part.close()
            token.undeclare()
            return EXIT_ERROR
        learner, evaluator, logger = parts.learner, parts.evaluator, parts.logger
        try:
            if learner.resume():
                log.info("resumed from %s/latest.pt at %d env steps", out, learner.env_steps)
        except CheckpointError as err:
            log.error("cannot resume from %s: %s", out / "latest.pt", err)
            for part in (stream, weights, credits, members):
                part.close()
            token.undeclare()
            logger.close()
            return EXIT_ERROR
        if evaluator is not None:  # evaluations in a process of their own: no CPU or GIL taken from the updates
            from zenav.actors.greedy_eval import eval_process_pool

            evaluator.executor = eval_process_pool()
        status = lambda: learner_status(learner, stream, members, evaluator, out)  # noqa: E731
        server = StatusServer(session, cfg.name, status)  # zenav/<run>/status -> JSON
        eval_thread = threading.Thread(target=_evaluate_periodically, args=(evaluator, learner, logger, stop),
                                       daemon=True, name="greedy-eval") if evaluator else None
        log.info("learner %s (%s) for run %s on %s", cfg.algo, cfg.profile, cfg.name, pcfg.zenoh.where())
        announcer = threading.Thread(target=credits.announce_until, args=(stop,), daemon=True, name="credits-keepalive")
        code = EXIT_OK
        try:
            announcer.start()
            if eval_thread:
                eval_thread.start()
            learner.run(stop)
        except DivergenceError as err:
            log.error("training diverged: %s", err)
            code = EXIT_DIVERGED
        except Exception as err:  # into learner.log too, not only the console
            log.exception("learner failed")
            learner.stop(StopReason.FAILED, f"{type(err).__name__}: {err}")
            code = EXIT_ERROR
        finally:
            stop.set()
            announcer.join(timeout=5)
            if eval_thread:
                eval_thread.join(timeout=60)
            if evaluator is not None and learner.updates > 0 and learner.delivered is not None and code == EXIT_OK:
                try:
                    evaluator.run(learner.delivered, learner.env_steps, logger)
                except Exception:  # a broken evaluation process must not lose the final status
                    log.exception("final greedy evaluation failed")
            if evaluator is not None and evaluator.executor is not None:
                evaluator.executor.shutdown(wait=False, cancel_futures=True)
            server.close()
            unprocessed = _unprocessed_rows(stream)
            final = status()
            for actor in final["actors"]:  # the transport's count = learner's received + these
                actor["unprocessed_at_stop"] = unprocessed.get(actor["id"], 0)
            final["unprocessed_at_stop"] = sum(unprocessed.values())
            write_final_status(out, final)
            parts.algorithm.close()  # SAC's policy process under split_update
            for part in (weights, credits, members):
                part.close()
            token.undeclare()
            logger.close()
    return code


def _unprocessed_rows(stream: Any) -> dict[str, int]:
    """Close the (Zenoh) stream and count, per actor, the transitions it had decoded that the stopped learner never took."""
    rows: dict[str, int] = {}
    items = stream.drain()
    stream.close()
    items += stream.drain()  # what the drain threads queued before they ended, closing included
    for sender, _, payload in items:
        if hasattr(payload, "size"):
            rows[sender] = rows.get(sender, 0) + int(payload.size)
    for sender, lost in stream.lost_at_close.items():  # decoded while closing, the queue full
        rows[sender] = rows.get(sender, 0) + lost
    return rows


def _evaluate_periodically(evaluator: Any, learner: Any, logger: Any, stop: Any) -> None:
    while not stop.is_set():
        time.sleep(0.5)
        if evaluator.due(learner.env_steps) and learner.delivered is not None and learner.updates > 0:
            try:
                evaluator.run(learner.delivered, learner.env_steps, logger)
            except Exception:  # an evaluation bug must not kill training
                log.exception("greedy evaluation failed")
                evaluator.next_at = learner.env_steps + evaluator.every


def learner_status(learner: Any, stream: Any, members: Any, evaluator: Any, run_dir: Path) -> dict[str, Any]:
    """The learner's status() with the transport's view of each actor: membership, heartbeats, gaps, lag."""
    from zenav.deploy.roles.build import best_status

    status = learner.status()
    counters = stream.counters()
    alive = members.alive_ids("actor")
    now = time.time()
    actors = []
    for sender, c in sorted(counters.items()):
        mine = status["senders"].get(sender, {})
        actors.append({
            "id": sender, "alive": sender in alive, "host": c["host"], "pid": c["pid"],
            "last_heartbeat": c["last_seen"], "heartbeat_age_s": None if not c["last_seen"] else round(now - c["last_seen"], 3),
            "env_steps_per_s": c["env_steps_per_s"], "policy_version": c["policy_version"], "policy_lag": mine.get("policy_lag"),
            "transitions": c["transitions"], "dropped": mine.get("dropped", 0), "missing": c["missing"],
            "frames_bad": c["frames_bad"], "restarts": c["restarts"], "credit_resets": mine.get("credit_resets", 0),
        })
    for actor_id in sorted(alive - set(counters)):  # joined, nothing received yet: the same fields, unknown ones None
        actors.append({
            "id": actor_id, "alive": True, "host": None, "pid": None, "last_heartbeat": None, "heartbeat_age_s": None,
            "env_steps_per_s": None, "policy_version": None, "policy_lag": None, "transitions": 0, "dropped": 0,
            "missing": 0, "frames_bad": {}, "restarts": 0, "credit_resets": 0,
        })
    status.update(
        actors_alive=len(alive), actors=actors, run_dir=str(run_dir),
        missing_transitions=sum(c["missing"] for c in counters.values()),
        bad_frames=sum(sum(c["frames_bad"].values()) for c in counters.values()),
        refused=stream.refused(),  # frames refused without a sender entry (oversized, unauthenticated...), senders forgotten
        eval_success_rate=None if evaluator is None else evaluator.last,
        eval_history=[] if evaluator is None else list(evaluator.history),
        eval_best=best_status(evaluator, run_dir),
        host=socket.gethostname(), pid=os.getpid(),
    )
    return status


def limit_blas_threads(threads: int) -> None:
    """At most `threads` BLAS threads in this process (0: leave numpy's default). OpenBLAS's workers spin
    while they wait, so an actor's unneeded ones take cycles from the learner on the next core."""
    if threads > 0:
        from threadpoolctl import threadpool_limits

        threadpool_limits(threads, user_api="blas")


def actor_main(pcfg: ActorProcessConfig, stop: Any = None) -> int:
    """One actor process: K envs, local policy, transitions out over Zenoh."""
    from zenav.actors.actor import Actor
    from zenav.deploy.transport.status import declare_alive
    from zenav.deploy.transport.zenoh import ZenohTransitionSink, ZenohWeightSource, open_session

    actor_id, run = pcfg.actor.actor_id, pcfg.run
    setup_logging(Path(pcfg.log_file) if pcfg.log_file else None, console_level=pcfg.console_level)
    stop = stop if stop is not None else threading.Event()
    stop_on_signals(stop)
    starting = threading.Event()
    watch_stop(stop, starting)
    limit_blas_threads(pcfg.threads)  # the policy is numpy: an actor process never imports torch
    session = open_session(pcfg.zenoh.session_config(), actor_id, pcfg.zenoh.where())
    if session is None:
        return EXIT_ERROR
    with session:
        token = declare_alive(session, run, "actor", actor_id)  # membership: the learner sees us join/leave
        # transitions/episodes -> learner; credits <- learner (the first frame goes out, the rest waits for credits)
        sink = ZenohTransitionSink(session, run, actor_id, initial_credit=1)
        weights = ZenohWeightSource(session, run)  # weights <- learner (get, then subscription)
        try:
            actor = Actor(pcfg.actor, sink, weights)
        except Exception:  # a bad setting (no such map...): into the actor's log, where the supervisor looks
            log.exception("%s: cannot start", actor_id)
            for part in (sink, weights):
                part.close()
            token.undeclare()
            return EXIT_ERROR
        code = EXIT_OK
        try:
            log.info("%s: waiting for a learner on %s (run %s)", actor_id, pcfg.zenoh.where(), run)
            stop_on_signals(stop, interrupt=True)  # fetching weights waits up to weights_timeout_s: a signal cuts it short
            starting.set()
            try:
                if not stop.is_set():
                    actor.start()
            finally:
                starting.clear()
                stop_on_signals(stop)
            while not stop.is_set():
                actor.step(credit_timeout=0.5)
                if actor.env_steps_per_s:
                    sink.note_env_steps_per_s(actor.env_steps_per_s)
            actor.flush()
        except StopRequested:
            log.info("%s: stopped while waiting for a learner", actor_id)
        except TimeoutError as err:
            log.error("%s", err)
            code = EXIT_NO_LEARNER
        except Exception:  # into the actor's log, where the supervisor looks for why it died
            log.exception("%s failed", actor_id)
            code = EXIT_ERROR
        finally:
            actor.close()
            for part in (sink, weights):
                part.close()
            token.undeclare()
    return code


def router_main(zenoh: ZenohEndpoints, stop: Any = None) -> int:
    """A Zenoh router for multi-host runs: actors and learner connect to it."""
    from zenav.deploy.transport.zenoh import listen_endpoints, open_session

    zenoh = dataclasses.replace(zenoh, mode="router", connect=[])
    setup_logging()
    stop = stop if stop is not None else threading.Event()
    stop_on_signals(stop)
    config = zenoh.session_config()
    session = open_session(config, "router", zenoh.listen)
    if session is None:
        return EXIT_ERROR
    with session:
        log.info("zenoh router listening on %s; Ctrl-C to stop", ", ".join(listen_endpoints(config)))
        while not stop.is_set():
            stop.wait(0.5)
    return EXIT_OK
