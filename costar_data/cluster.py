"""Joining a Ray cluster, or starting a private one: shared by collection and the online loop.

Both ``costar-collect --backend ray`` and ``costar-finetune --backend ray`` take the same
``--address``: ``auto``, a head's ``HOST:PORT``, or empty (``RAY_ADDRESS`` when it is set,
otherwise a private instance on the loopback interface, shut down when the run ends). Ray is an
optional dependency; without it these helpers fail with one line saying what to install.
"""

from __future__ import annotations

import os
import socket
from typing import Any

RAY_MISSING = ("backend 'ray' needs Ray, which is not installed: pip install 'costar_data[ray]' "
               "(or pip install 'ray>=2.9')")
# Ray advertises a node's outward IP even when told 127.0.0.1, unless this switch (its setting
# for single-machine macOS/Windows instances) is off; read once, when ray is imported.
_LOOPBACK_SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
# Seconds to wait for a TCP answer from the head before giving up.
_CONNECT_TIMEOUT_S = 10.0


def first_line(error: BaseException) -> str:
    """``Type: first line of the message`` (Ray's errors carry whole remote tracebacks)."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return f"{type(error).__name__}: {lines[0][:200]}" if lines else type(error).__name__


def is_private(address: str) -> bool:
    """No address and no ``RAY_ADDRESS``: the run starts (and stops) its own instance."""
    return not address and "RAY_ADDRESS" not in os.environ


def import_ray(private: bool) -> Any:
    """The ``ray`` module, or a one-line RuntimeError saying how to install it."""
    if private:
        os.environ.setdefault(_LOOPBACK_SWITCH, "0")
    try:
        import ray
    except ImportError:
        raise RuntimeError(RAY_MISSING) from None
    return ray


def _check_reachable(address: str) -> None:
    """Fail in seconds, not never, on a HOST:PORT where no Ray head listens (``ray.init``
    retries an unreachable head forever)."""
    host, sep, port = address.rpartition(":")
    if address == "auto" or "://" in address or not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=_CONNECT_TIMEOUT_S).close()
    except OSError as error:
        raise RuntimeError(f"backend 'ray': no Ray head answers at {address} "
                           f"({error.strerror or error})") from None


def connect(ray: Any, address: str, private: bool, cpus: int) -> bool:
    """Join the cluster (or start a private loopback instance with at least ``cpus`` CPUs);
    True when this call started Ray, so the caller shuts it down.

    A process already connected (``ray.init`` done by the caller, e.g. a notebook or a test)
    is used as it is and left running.
    """
    if ray.is_initialized():
        return False
    where = ("a private Ray instance" if private
             else f"the Ray cluster at {address or os.environ.get('RAY_ADDRESS')}")
    if not private:
        _check_reachable(address or os.environ.get("RAY_ADDRESS", ""))
    try:
        if private:
            ray.init(address="local", num_cpus=max(cpus, os.cpu_count() or 1),
                     include_dashboard=False, logging_level="WARNING",
                     _node_ip_address="127.0.0.1")
        else:
            ray.init(address=address or None, logging_level="WARNING")
    except Exception as error:  # ray raises ConnectionError, ValueError, RuntimeError, ...
        raise RuntimeError(f"backend 'ray': cannot start or join {where} "
                           f"({first_line(error)})") from None
    return True
