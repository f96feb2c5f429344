"""`AlgoConfig.compile`: each update's loss computations as torch.compile'd graphs.

The compiled update must compute what the eager one does (to float rounding, from the same random
draws), must not let an actor loss reach the critics' gradients, and a machine where compiling
fails must warn and go on eagerly, bit for bit the eager update.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from zenav.learner.algorithms import make_algorithm
from test_algorithms import make_batch, one_thread, params, same, small  # noqa: F401 (one_thread: autouse, one torch thread)


@pytest.fixture(autouse=True)
def compiling():
    """The suite runs torch.compile eagerly (TORCH_COMPILE_DISABLE, tests/conftest.py); these tests compile."""
    import torch._dynamo

    # an earlier in-process run of the default (compile on) under the switch left dynamo's verdict
    # "skip" on the loss functions' code; reset forgets it, so these compile for real
    torch._dynamo.reset()
    with torch._dynamo.config.patch(disable=False):
        yield
    torch._dynamo.reset()


def compiled_graphs() -> int:
    """Graphs dynamo has compiled in this process so far."""
    from torch._dynamo.utils import counters

    return counters["stats"]["unique_graphs"]


def weighted_batch(seed: int):
    """A batch as the small profile's SAC samples it: 3-step discounts and importance weights."""
    batch = make_batch(seed)
    rng = np.random.default_rng(100 + seed)
    size = batch.rewards.shape[0]
    return batch._replace(discounts=np.full(size, 0.99 ** 3, np.float32),
                          weights=rng.uniform(0.5, 1.0, size).astype(np.float32))


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_a_compiled_update_computes_the_eager_update(algo):
    eager = make_algorithm(small(algo))
    compiled = make_algorithm(small(algo, compile=True))
    graphs = compiled_graphs()
    for step in range(4):
        batch = weighted_batch(step)
        expected, got = eager.update(batch), compiled.update(batch)
        assert compiled._critic_graph.compiled is not None  # it compiled: no fallback to eager
        np.testing.assert_allclose(got.pop("td_errors"), expected.pop("td_errors"), rtol=1e-4, atol=1e-5)
        assert got.keys() == expected.keys()
        for key, value in expected.items():
            assert got[key] == pytest.approx(value, rel=1e-4, abs=1e-5), key
    assert compiled._actor_graph.compiled is not None
    assert compiled_graphs() >= graphs + 2  # the critics' and the actor's losses, each a graph
    for a, b in zip(params(eager.actor) + params(eager.qf), params(compiled.actor) + params(compiled.qf), strict=True):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-5)
    assert not same(params(eager.qf), params(make_algorithm(small(algo)).qf))  # the four updates moved the critics
    assert torch.equal(compiled.generator.get_state(), eager.generator.get_state())  # the same draws, as many


def test_a_compiled_actor_step_reaches_the_actor_only():
    sac = make_algorithm(small("sac", compile=True))
    batch = weighted_batch(0)
    sac.update(batch)  # compiles both graphs
    for param in [*sac.qf.parameters(), *sac.actor.parameters()]:
        param.grad = None
    critics_before = params(sac.qf)
    sac._actor_step(sac.qf, sac.generator, torch.from_numpy(batch.obs), sac.log_alpha.detach().exp())
    assert all(param.grad is None for param in sac.qf.parameters())
    assert all(param.grad is not None and param.grad.abs().sum() > 0 for param in sac.actor.parameters())
    assert same(params(sac.qf), critics_before)


def test_a_compile_that_fails_warns_once_and_updates_eagerly(monkeypatch, caplog):
    tried = []

    def failing_compile(fn, **kwargs):
        def call(*args):
            tried.append(fn.__name__)
            raise RuntimeError("InvalidCxxCompiler: No working C++ compiler found in torch._inductor.config.cpp.cxx")
        return call

    monkeypatch.setattr(torch, "compile", failing_compile)
    eager = make_algorithm(small("sac"))
    failing = make_algorithm(small("sac", compile=True))
    with caplog.at_level(logging.WARNING, logger="zenav.learner"):
        for step in range(3):
            batch = weighted_batch(step)
            expected, got = eager.update(batch), failing.update(batch)
            np.testing.assert_array_equal(got.pop("td_errors"), expected.pop("td_errors"))
            assert got == expected
    assert tried == ["_critic_losses", "_actor_losses"]  # one try of each graph, then eager for good
    warnings = [record.getMessage() for record in caplog.records if "torch.compile of" in record.getMessage()]
    assert len(warnings) == 2
    assert "SAC's critic loss" in warnings[0] and "No working C++ compiler" in warnings[0]
    assert same(params(failing.actor) + params(failing.qf), params(eager.actor) + params(eager.qf))


def test_compile_with_a_second_update_thread_is_refused():
    from zenav.learner.config import ConfigError, algo_config

    with pytest.raises(ConfigError, match="parallel_update's second thread is not supported"):
        algo_config("sac", "small", compile=True, parallel_update=True)
    assert algo_config("sac", "small", compile=True, split_update=True).compile
