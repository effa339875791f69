"""Connecting to the services a run needs, Ray and MLflow, failing fast and by name.

An address that nothing answers on would otherwise hang: ``ray.init`` retries a dead
GCS for minutes and an MLflow client retries an unreachable server for longer. Each
address is first probed with a TCP connection within ``runtime.connect_timeout_s``.
"""

from __future__ import annotations

import os
import socket
from urllib.parse import urlsplit

from byot_ray.config import Config


class UnreachableError(ConnectionError):
    """A configured service address that does not answer; the message names it."""


def host_port(address: str, default_port: int) -> tuple[str, int] | None:
    """``(host, port)`` of ``host:port``, ``ray://host:port`` or ``http(s)://host:port``;
    None for addresses that are not network endpoints (``auto``, ``local``, ``file:``...)."""
    if address in ("auto", "local") or address.startswith(("file:", "sqlite:", "databricks")):
        return None
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if not parts.hostname:
        return None
    port = parts.port or {"https": 443, "http": 80}.get(parts.scheme, default_port)
    return parts.hostname, port


def probe(address: str, what: str, timeout_s: float, default_port: int) -> None:
    """Raise ``UnreachableError`` naming ``what`` and ``address`` unless a TCP connection
    to it opens within ``timeout_s``."""
    hp = host_port(address, default_port)
    if hp is None:
        return
    try:
        with socket.create_connection(hp, timeout=timeout_s):
            pass
    except OSError as exc:
        raise UnreachableError(f"{what} {redact(address)} is unreachable ({exc.strerror or exc}) within "
                               f"{timeout_s:g} s (runtime.connect_timeout_s)") from None


def redact(uri: str) -> str:
    """A URI with any password replaced by ``***`` (for logs, params and messages)."""
    parts = urlsplit(uri)
    if parts.password is None:
        return uri
    netloc = parts.netloc.replace(f":{parts.password}@", ":***@", 1)
    return parts._replace(netloc=netloc).geturl()


def connect_ray(cfg: Config) -> bool:
    """Join ``runtime.ray_address`` / ``$RAY_ADDRESS`` if given, else start a local Ray
    (never a stale cluster some earlier ``ray start`` left named in Ray's temp folder).
    Returns True when this process started Ray (and so must shut it down)."""
    import ray

    if ray.is_initialized():
        return False
    address = cfg.runtime.ray_address or os.environ.get("RAY_ADDRESS")
    env = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}
    if address:
        probe(address, "Ray cluster", cfg.runtime.connect_timeout_s, default_port=6379)
        ray.init(address=address, runtime_env=env)
        return False
    ray.init(address="local", num_cpus=cfg.runtime.num_cpus, include_dashboard=cfg.runtime.include_dashboard,
             dashboard_host=cfg.runtime.dashboard_host, runtime_env=env, logging_level="WARNING")
    return True


def alive_nodes() -> list[dict[str, float]]:
    import ray

    return [n["Resources"] for n in ray.nodes() if n.get("Alive")]
