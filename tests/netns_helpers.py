"""Two test hosts: Linux network namespaces joined by a veth pair (as root), always torn down."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator

import pytest


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@contextlib.contextmanager
def two_hosts(prefix: str, subnet_octet: int) -> Iterator[tuple[str, str, str]]:
    """(learner namespace, actor namespace, learner address) on 10.<subnet_octet>.x.0/24; skips the test where not allowed."""
    if shutil.which("ip") is None:
        pytest.skip("iproute2's `ip` is not installed")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = f"{os.getpid() % 100000}"
    learner_ns, actor_ns = f"zenav-{prefix}l{tag}", f"zenav-{prefix}a{tag}"
    subnet = f"10.{subnet_octet}.{os.getpid() % 250}"
    created: list[str] = []
    try:
        for ns in (learner_ns, actor_ns):
            try:
                _ip("netns", "add", ns)
            except subprocess.CalledProcessError as err:
                pytest.skip(f"cannot create network namespaces here: {err.stderr.decode().strip()}")
            created.append(ns)
        left, right = f"z{prefix}-l{tag}", f"z{prefix}-a{tag}"
        _ip("link", "add", left, "netns", learner_ns, "type", "veth", "peer", "name", right, "netns", actor_ns)
        for ns, dev, host in ((learner_ns, left, 1), (actor_ns, right, 2)):
            _ip("-n", ns, "addr", "add", f"{subnet}.{host}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield learner_ns, actor_ns, f"{subnet}.1"
    finally:
        for ns in created:  # deleting a namespace deletes its end of the veth pair, and so the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
