"""SAC's policy step in a process of its own (`AlgoConfig.split_update`).

At the small profile an update is bound by per-operator overhead, most of it under the GIL, so a
second thread in the learner gains nothing (`parallel_update`), while the actors leave most of a
second core idle. A second *process* escapes the GIL. `PolicyStep` starts one that owns the
actor's and the temperature's step (`SAC._actor_step`, the same code). Each update, the learner:

1. reads back the actor and log-alpha the policy process last published;
2. hands it the batch's observations through a ring of shared-memory slots;
3. takes the critics' step itself (the target's next actions from that actor, its alpha);
4. publishes the new critics, which the policy process reads before its next step.

What that changes against the sequential update (critics, then the actor against the updated
critics): the actor steps against the critics as they were before this update's critics' step, or
older when the policy process falls behind (at most `slots` batches: then the learner waits for
it), and the critics' target uses the actor and temperature of the last policy step published.
Every batch gets exactly one policy step, on the same observations as its critics' step. The lag
depends on timing, so a run is not bit-reproducible. `state_dict` first lets the policy process
finish every batch handed over and takes its actor, optimiser and generator states, so a
checkpoint holds an actor that has taken exactly as many steps as the critics, and loads into a
learner of either kind.

Parameters cross between the processes as flat float32 tensors in shared memory, copied under a
lock; the slots and their order are kept by two semaphores. CPU only.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import queue
import signal
from collections.abc import Callable, Iterator
from typing import Any

import torch
import torch.multiprocessing as torch_mp
from torch import nn

from zenav.common.fastexit import exit_process

_PUBLISHED, _DIVERGED, _CONSUMED = 0, 1, 2
"""Counters the policy process keeps in shared memory: policy steps published, steps refused as
divergent, batches taken from the ring."""
METRIC_NAMES = ("actor_loss", "alpha", "alpha_loss", "entropy")
_MESSAGE_BYTES = 512
_START_TIMEOUT_S = 120.0
"""How long the learner waits for a reply of the policy process (its start-up imports torch)."""
_POLL_S = 0.5


class PolicyProcessError(RuntimeError):
    """The policy process of a split update died or failed; the message says how."""


def _flat_views(params: list[torch.Tensor], flat: torch.Tensor) -> list[torch.Tensor]:
    """Views into `flat` shaped like `params`, one after another."""
    views, offset = [], 0
    for param in params:
        views.append(flat[offset:offset + param.numel()].view_as(param))
        offset += param.numel()
    return views


def _numel(module: nn.Module) -> int:
    return sum(param.numel() for param in module.parameters())


class _OtherSideGone(Exception):
    """The process on the other side of a lock died (it may have died holding it)."""


@contextlib.contextmanager
def _holding(lock: Any, other_alive: Callable[[], bool]) -> Iterator[None]:
    """`with lock:` that gives up with _OtherSideGone once `other_alive()` is False.

    A process killed while it holds a multiprocessing lock never releases it, so a plain `with`
    would wait forever: the policy process, orphaned by a SIGKILLed learner, would live on holding
    the learner's inherited stdout and stderr (a launcher reading them to their end then hangs)."""
    while not lock.acquire(timeout=_POLL_S):
        if not other_alive():
            raise _OtherSideGone()
    try:
        yield
    finally:
        lock.release()


@dataclasses.dataclass
class _Shared:
    """What the two processes share: the tensors (in shared memory) and the synchronisation objects."""

    ring: torch.Tensor  # (slots, batch_size, obs_dim) float32: the observations of the batches handed over
    ring_rows: torch.Tensor  # (slots,) int64: rows used in each slot
    ring_scale: torch.Tensor  # (slots,) float64: each batch's learning-rate scale (AlgoConfig.lr_anneal_updates)
    critics: torch.Tensor  # the critics' parameters, flat
    actor: torch.Tensor  # the actor's parameters, flat
    log_alpha: torch.Tensor  # (1,)
    metrics: torch.Tensor  # (len(METRIC_NAMES),) float64, of the last policy step published
    counters: torch.Tensor  # (3,) int64: _PUBLISHED, _DIVERGED, _CONSUMED
    message: torch.Tensor  # (_MESSAGE_BYTES,) uint8: the last divergence, utf-8
    free: Any  # semaphore: slots the learner may fill
    items: Any  # semaphore: slots the policy process may take
    critics_lock: Any
    actor_lock: Any


def _policy_main(cfg: Any, obs_dim: int, act_dim: int, shared: _Shared, conn: Any, parent_pid: int) -> None:
    """The policy process: SAC's actor and temperature steps on the batches the learner hands over."""
    from zenav.learner.algorithms import SAC, DivergenceError, flush_denormals

    # Ctrl-C reaches the whole process group: the learner stops gracefully and writes its final
    # checkpoint, which needs this process's state, so only the learner stops it (close, or its exit)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    torch.set_num_threads(1)
    flush_denormals()
    # the learner keeps the delivered average itself (policy_average): none here
    sac = SAC(dataclasses.replace(cfg, split_update=False, policy_average=0.0), obs_dim, act_dim)
    critic_params, actor_params = list(sac.qf.parameters()), list(sac.actor.parameters())
    critic_views, actor_views = _flat_views(critic_params, shared.critics), _flat_views(actor_params, shared.actor)
    slots = shared.ring.shape[0]
    loaded, anneal = False, bool(cfg.lr_anneal_updates)

    def learner_alive() -> bool:
        return os.getppid() == parent_pid

    def step(apply: bool) -> None:
        """Take the next slot: one policy step on it (`apply`), or drop it (a state was loaded over it)."""
        consumed = int(shared.counters[_CONSUMED])
        slot = consumed % slots
        obs = shared.ring[slot, : int(shared.ring_rows[slot])].clone()
        scale = float(shared.ring_scale[slot])
        shared.free.release()
        if apply:
            if anneal:  # the rates the learner's critics' step uses for the same batch
                sac.scale_rates(scale)
            with _holding(shared.critics_lock, learner_alive), torch.no_grad():
                torch._foreach_copy_(critic_params, critic_views)
            try:
                metrics = sac._actor_step(sac.qf, sac.generator, obs, sac.log_alpha.detach().exp())
            except DivergenceError as err:
                text = str(err).encode()[: _MESSAGE_BYTES - 1]
                with _holding(shared.actor_lock, learner_alive):
                    shared.message.zero_()
                    shared.message[: len(text)] = torch.frombuffer(bytearray(text), dtype=torch.uint8)
                    shared.counters[_DIVERGED] += 1
            else:
                publish([metrics[name] for name in METRIC_NAMES])
        with _holding(shared.actor_lock, learner_alive):
            shared.counters[_CONSUMED] = consumed + 1

    def publish(metrics: list[float] | None = None) -> None:
        with _holding(shared.actor_lock, learner_alive), torch.no_grad():
            torch._foreach_copy_(actor_views, actor_params)
            shared.log_alpha.copy_(sac.log_alpha.detach().reshape(1))
            if metrics is not None:
                shared.metrics.copy_(torch.tensor(metrics, dtype=torch.float64))
                shared.counters[_PUBLISHED] += 1

    def drain(apply: bool) -> None:
        while shared.items.acquire(block=False):
            step(apply)

    try:
        while True:
            if conn.poll():
                kind, payload = conn.recv()
                payload = _from_bytes(payload)
                if kind == "stop":  # the learner waits for this exit: no second of torch's module teardown
                    exit_process(0)
                if kind == "load":  # batches handed over before the load belong to the state it replaces
                    drain(apply=False)
                    load_policy_state(sac, sac.generator, payload)
                    sac.qf.load_state_dict(payload["qf"])
                    loaded = True
                    publish()
                    conn.send(("ok", _to_bytes(None)))
                elif kind == "state":  # every batch handed over gets its step first: the state matches the critics'
                    drain(apply=loaded)
                    conn.send(("state", _to_bytes(policy_state(sac, sac.generator))))
                continue
            if not shared.items.acquire(timeout=0.05):
                if not learner_alive():
                    return
                continue
            step(apply=loaded)
    except (EOFError, _OtherSideGone):  # the learner closed its end of the pipe, or died: nothing to report to
        return
    except BaseException as err:  # noqa: BLE001 (reported to the learner, which raises it there)
        try:
            conn.send(("error", f"{type(err).__name__}: {err}"))
        except (OSError, ValueError):
            pass
        raise


def _to_bytes(value: Any) -> bytes:
    """States cross the pipe as torch.save bytes (not as shared tensors, which would pass file descriptors)."""
    buffer = io.BytesIO()
    torch.save(value, buffer)
    return buffer.getvalue()


def _from_bytes(data: bytes) -> Any:
    return torch.load(io.BytesIO(data), weights_only=True)


def policy_state(sac: Any, generator: torch.Generator) -> dict[str, Any]:
    """What the policy step owns: the actor, log-alpha, their optimisers and the generator of its draws
    (the policy process's own; the learner's `actor_generator`). The learner's optimisers carry its
    config's learning rates, so a state it sends sets them too."""
    return {"actor": sac.actor.state_dict(), "actor_optimizer": sac.actor_optimizer.state_dict(),
            "log_alpha": sac.log_alpha.detach().clone(), "alpha_optimizer": sac.alpha_optimizer.state_dict(),
            "rng_state": generator.get_state()}


def load_policy_state(sac: Any, generator: torch.Generator, state: dict[str, Any]) -> None:
    """`policy_state`'s output into `sac` and `generator`."""
    sac.actor.load_state_dict(state["actor"])
    sac.actor_optimizer.load_state_dict(state["actor_optimizer"])
    sac.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
    with torch.no_grad():
        sac.log_alpha.copy_(state["log_alpha"])
    generator.set_state(state["rng_state"])


class PolicyStep:
    """The learner's side of a split SAC update: starts the policy process and trades with it.

    Call order per update: `pull` (the latest actor and log-alpha into the learner's own), `submit`
    (the batch's observations), the critics' step, `push` (the new critics), `metrics`. `load` gives
    the policy process a state (before the first update and after every `load_state_dict`); `state`
    takes its state back once every batch handed over has had its step.
    """

    def __init__(self, cfg: Any, obs_dim: int, act_dim: int, actor: nn.Module, critics: nn.Module,
                 slots: int = 4) -> None:
        if slots < 1:
            raise ValueError(f"slots must be >= 1, got {slots}")
        ctx = torch_mp.get_context("spawn")
        self.batch_size, self.slots = int(cfg.batch_size), int(slots)
        self.shared = _Shared(
            ring=torch.zeros(slots, self.batch_size, obs_dim).share_memory_(),
            ring_rows=torch.zeros(slots, dtype=torch.int64).share_memory_(),
            ring_scale=torch.ones(slots, dtype=torch.float64).share_memory_(),
            critics=torch.zeros(_numel(critics)).share_memory_(), actor=torch.zeros(_numel(actor)).share_memory_(),
            log_alpha=torch.zeros(1).share_memory_(),
            metrics=torch.zeros(len(METRIC_NAMES), dtype=torch.float64).share_memory_(),
            counters=torch.zeros(3, dtype=torch.int64).share_memory_(),
            message=torch.zeros(_MESSAGE_BYTES, dtype=torch.uint8).share_memory_(),
            free=ctx.Semaphore(slots), items=ctx.Semaphore(0), critics_lock=ctx.Lock(), actor_lock=ctx.Lock())
        self._critic_views = _flat_views(list(critics.parameters()), self.shared.critics)
        self._actor_views = _flat_views(list(actor.parameters()), self.shared.actor)
        self._conn, child_conn = ctx.Pipe()
        self.process = ctx.Process(target=_policy_main, name="zenav-policy-step", daemon=True,
                                   args=(cfg, obs_dim, act_dim, self.shared, child_conn, os.getpid()))
        self.process.start()
        child_conn.close()
        self.submitted = 0
        """Batches handed over (the policy process counts the ones it took in the same way, so both
        sides agree on the slot of each)."""
        self.loaded = False
        """Whether the policy process holds the learner's current state (False until `load`)."""
        self._published = 0
        self._diverged = 0

    # -- per update ------------------------------------------------------------------------------

    def pull(self, actor: nn.Module, log_alpha: torch.Tensor) -> None:
        """The actor and log-alpha of the last policy step published, into `actor` and `log_alpha`."""
        self._check()
        with self._hold(self.shared.actor_lock), torch.no_grad():
            if int(self.shared.counters[_DIVERGED]) > self._diverged:
                self._diverged = int(self.shared.counters[_DIVERGED])
                text = bytes(self.shared.message.tolist()).rstrip(b"\0").decode(errors="replace")
                from zenav.learner.algorithms import DivergenceError

                raise DivergenceError(f"{text} (in the policy process)")
            published = int(self.shared.counters[_PUBLISHED])
            if published != self._published:
                torch._foreach_copy_(list(actor.parameters()), self._actor_views)
                log_alpha.copy_(self.shared.log_alpha[0])
                self._published = published

    def submit(self, obs: torch.Tensor, lr_scale: float = 1.0) -> None:
        """Hand the batch's observations (B, obs_dim) over, with the learning-rate scale of its update
        (`AlgoConfig.lr_scale`); waits while every slot is taken."""
        rows = obs.shape[0]
        if rows > self.batch_size:
            raise ValueError(f"a split update takes batches of at most batch_size = {self.batch_size} rows, got {rows}")
        while not self.shared.free.acquire(timeout=_POLL_S):
            self._check()
        slot = self.submitted % self.slots
        self.shared.ring[slot, :rows].copy_(obs)
        self.shared.ring_rows[slot] = rows
        self.shared.ring_scale[slot] = lr_scale
        self.submitted += 1
        self.shared.items.release()

    def push(self, critics: nn.Module) -> None:
        """The critics after this update's step, for the policy process's next step."""
        with self._hold(self.shared.critics_lock), torch.no_grad():
            torch._foreach_copy_(self._critic_views, list(critics.parameters()))

    def metrics(self) -> dict[str, float]:
        """The actor's and temperature's metrics of the last policy step published, and "policy_step_lag": the
        batches handed over that the policy process has not finished (0 or 1 while it keeps up; at most
        `slots` waiting and the one in hand)."""
        with self._hold(self.shared.actor_lock):
            values = self.shared.metrics.tolist()
            consumed = int(self.shared.counters[_CONSUMED])
        return {**dict(zip(METRIC_NAMES, values)), "policy_step_lag": float(self.submitted - consumed)}

    # -- states ----------------------------------------------------------------------------------

    def load(self, state: dict[str, Any], actor: nn.Module, critics: nn.Module) -> None:
        """Give the policy process this state (actor, qf, their optimisers, log_alpha, rng_state);
        batches handed over before it are dropped."""
        self.push(critics)
        with self._hold(self.shared.actor_lock), torch.no_grad():
            torch._foreach_copy_(self._actor_views, list(actor.parameters()))
            self.shared.log_alpha.copy_(state["log_alpha"].reshape(1))
            alpha = float(state["log_alpha"].exp())
            self.shared.metrics.copy_(torch.tensor([0.0, alpha, 0.0, 0.0], dtype=torch.float64))
        self._request("load", state)
        self._published = int(self.shared.counters[_PUBLISHED])
        self.loaded = True

    def state(self) -> dict[str, Any]:
        """The policy process's state once it has stepped on every batch handed over."""
        return self._request("state", None)

    def close(self) -> None:
        """Stop the policy process (idempotent)."""
        if self.process.is_alive():
            try:
                self._conn.send(("stop", _to_bytes(None)))
            except (OSError, ValueError):
                pass
            self.process.join(timeout=10)
            if self.process.is_alive():  # it ignores SIGTERM (see _policy_main)
                self.process.kill()
                self.process.join(timeout=5)
        self._conn.close()

    # -- helpers ---------------------------------------------------------------------------------

    def _request(self, kind: str, payload: Any) -> Any:
        self._check()
        try:
            self._conn.send((kind, _to_bytes(payload)))
        except OSError as err:  # a broken pipe: the process is gone, or going
            self.process.join(timeout=5)
            self._check()
            raise PolicyProcessError(f"the policy process stopped reading ({err})") from None
        waited = 0.0
        while not self._conn.poll(_POLL_S):
            waited += _POLL_S
            self._check()
            if waited >= _START_TIMEOUT_S:
                raise PolicyProcessError(f"the policy process did not answer a {kind!r} request within {waited:.0f} s")
        reply, value = self._conn.recv()
        if reply == "error":
            raise PolicyProcessError(f"the policy process failed: {value}")
        return _from_bytes(value)

    @contextlib.contextmanager
    def _hold(self, lock: Any) -> Iterator[None]:
        """The lock, or PolicyProcessError once the policy process is gone (it may have died holding it)."""
        try:
            with _holding(lock, self.process.is_alive):
                yield
        except _OtherSideGone:
            self._check()
            raise PolicyProcessError("the policy process exited") from None

    def _check(self) -> None:
        """PolicyProcessError if the policy process has exited (with its own error where it sent one)."""
        if self.process.is_alive():
            return
        detail = ""
        try:
            while self._conn.poll():
                reply, value = self._conn.recv()
                if reply == "error":
                    detail = f": {value}"
        except (EOFError, OSError, queue.Empty):
            pass
        raise PolicyProcessError(f"the policy process exited with code {self.process.exitcode}{detail}")
