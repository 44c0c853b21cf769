"""Connecting to Ray (issue 17), for the headless study (`bench.ray_engine`) and the
server's trial pool (`app.services.ray_pool`): the one place that calls `ray.init`.

An address is one of:
- "local": a new Ray on this machine, for this process only: its own processes, the
  given CPUs, no dashboard, and every port on loopback (below);
- "auto": the cluster this machine belongs to (a `ray start` on it);
- "host:port": a cluster's head node, by its GCS address;
- "ray://host:port": a cluster through Ray Client (needs `ray[client]`).

Loopback only: Ray's `ray.init(_node_ip_address="127.0.0.1")` and `ray start
--node-ip-address=127.0.0.1` both replace a loopback address by the machine's reachable
one (`ray._private.services.resolve_ip_for_localhost`), and its servers then listen on
every interface. Ray keeps a node on loopback only where it takes clusters to be
unsupported, which its environment variable `RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0` asks
for on any system; `LOOPBACK_ENV` is that setting. A local Ray gets it before `ray` is
imported, and a `ray start` of one's own (tests, `handover bench scale`) gets it in its
environment, and so does a driver joining a cluster at a loopback address (Ray would
otherwise look for that cluster at the machine's reachable address, where nothing
listens). It must not be set to join a cluster of several machines: the driver would then
call itself 127.0.0.1 to the other nodes.

Ray is the optional extra `.[ray]`; nothing imports it until an address is given.
"""

from __future__ import annotations

import ipaddress
import os
import socket
import sys
from collections.abc import Callable
from typing import Any, TypeVar

from app.learning.blas import single_threaded_blas

T = TypeVar("T")

LOCAL = "local"
AUTO = "auto"
CLIENT_SCHEME = "ray://"
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
EXTRA_HINT = "pip install '.[ray]'"
CONNECT_TIMEOUT_S = 5.0


def check_address(address: str) -> str:
    """`address` if it is one of the module docstring's forms, else ValueError naming it."""
    if address in (LOCAL, AUTO):
        return address
    rest = address.removeprefix(CLIENT_SCHEME)
    host, sep, port = rest.rpartition(":")
    if sep and host and port.isdigit() and 0 < int(port) < 65536:
        return address
    raise ValueError(
        f"a Ray address is 'local', 'auto', 'host:port' or 'ray://host:port', got {address!r}"
    )


def on_loopback(address: str) -> bool:
    """Whether `address` ("host:port", "ray://host:port") names a loopback host: a cluster
    of this machine alone, which its driver must join on loopback too."""
    host = address.removeprefix(CLIENT_SCHEME).rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def connect(address: str, *, cpus: int | None = None) -> bool:
    """Start ("local", with `cpus` CPUs or this process's cores) or join a Ray; returns
    whether this call connected (False: the process was connected already, and the caller
    must leave that Ray running). ValueError without the `ray` package, or for a Ray that
    cannot be joined, naming the address."""
    check_address(address)
    if address not in (LOCAL, AUTO):
        _check_listening(address)
    if (address == LOCAL or on_loopback(address)) and "ray" not in sys.modules:
        for name, value in LOOPBACK_ENV.items():  # read by Ray when it is imported
            os.environ[name] = value
    try:
        import ray
    except ImportError as exc:
        raise ValueError(f"Ray needs the ray package: {EXTRA_HINT}") from exc
    if ray.is_initialized():
        return False
    if address == LOCAL:
        ray.init(
            address="local",
            num_cpus=cpus or len(os.sched_getaffinity(0)),
            include_dashboard=False,
            log_to_driver=False,
        )
        return True
    try:
        ray.init(address=address, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise ValueError(f"cannot join the Ray cluster at {address!r}: {exc}") from exc
    return True


def _check_listening(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """ValueError naming `address` unless something accepts a TCP connection there (Ray
    itself retries a head that is not there for a minute or more before it gives up)."""
    host, _, port = address.removeprefix(CLIENT_SCHEME).rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ValueError(
            f"cannot join the Ray cluster at {address!r}: nothing answers there ({exc}); "
            "is `ray start --head` running on that machine?"
        ) from exc


def in_worker(fn: Callable[..., T], *args: Any) -> T:
    """`fn(*args)` with one BLAS thread: the body of every Ray task of the project (the
    study's simulations, the server's trials), which each get one CPU."""
    single_threaded_blas()
    return fn(*args)


def cluster_cpus() -> int:
    """The CPUs of the Ray this process is connected to (at least 1)."""
    import ray

    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def disconnect() -> None:
    """Leave the Ray (a local one stops with it)."""
    import ray

    ray.shutdown()
