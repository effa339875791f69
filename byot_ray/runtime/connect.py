"""Connecting to the services a run needs, Ray and MLflow, failing fast and by name.

An address that nothing answers on would otherwise hang: ``ray.init`` retries a dead
GCS for minutes and an MLflow client retries an unreachable server for longer. Each
address is first probed with a TCP connection within ``runtime.connect_timeout_s``.
"""

from __future__ import annotations

import ipaddress
import os
import socket
from urllib.parse import urlsplit

from byot_ray.config import Config
from byot_ray.redaction import redact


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


def connect_ray(cfg: Config) -> bool:
    """Join ``runtime.ray_address`` / ``$RAY_ADDRESS`` if given, else start a local Ray
    (never a stale cluster some earlier ``ray start`` left named in Ray's temp folder).
    Returns True when this process started Ray (and so must shut it down)."""
    import ray  # deferred, here and below: modules that never start Ray import this one (probe, hints), Ray takes 1.1 s

    if ray.is_initialized():  # e.g. a test, a notebook or a job entrypoint that called ray.init itself
        say_dashboard(_connected_dashboard_url())
        return False
    address = cfg.runtime.ray_address or os.environ.get("RAY_ADDRESS")
    env = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}
    if address:
        probe(address, "Ray cluster", cfg.runtime.connect_timeout_s, default_port=6379)
        say_dashboard(ray.init(address=address, runtime_env=env).dashboard_url)
        return False
    warning = dashboard_warning(cfg.runtime.dashboard_host, cfg.runtime.include_dashboard, token_auth_on())
    if warning:
        print(f"[byot_ray] warning: {warning}", flush=True)
    ctx = ray.init(address="local", num_cpus=cfg.runtime.num_cpus, include_dashboard=cfg.runtime.include_dashboard,
                   dashboard_host=cfg.runtime.dashboard_host, runtime_env=env, logging_level="WARNING")
    say_dashboard(ctx.dashboard_url)
    return True


def is_loopback(host: str) -> bool:
    """Whether ``host`` is this machine only (``localhost``, 127.0.0.0/8, ``::1``)."""
    if host.lower() in ("localhost", "localhost."):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:  # a host name: it may resolve to any interface
        return False


def dashboard_warning(host: str, include_dashboard: bool, auth: bool) -> str | None:
    """What to say about a local Ray whose dashboard host is not loopback (None if it is):
    its dashboard, and the Jobs API on it that runs commands, would be reachable from the network."""
    if is_loopback(host):
        return None
    where = ("the Ray dashboard and its Jobs API (which runs any command) listen there, reachable from the "
             "network" if include_dashboard else "with runtime.include_dashboard=true the Ray dashboard and its "
             "Jobs API (which runs any command) would listen there, reachable from the network")
    guard = ("token authentication is on, so callers need the token" if auth else
             "and token authentication is OFF (RAY_AUTH_MODE=disabled or a Ray without it): anyone who reaches "
             "it can run code on this machine")
    return (f"runtime.dashboard_host={host!r} is not a loopback address: {where}; {guard}. Keep 127.0.0.1 "
            "unless you mean to expose it")


def _connected_dashboard_url() -> str | None:
    """What ``ray.init()``'s context says as ``dashboard_url``, for a driver that is already
    connected (``RayContext`` reads it the same way); None in Ray Client mode."""
    import ray  # deferred (see connect_ray)

    if ray.util.client.ray.is_connected():
        return None
    from ray._private.worker import get_dashboard_url  # deferred (see connect_ray)

    try:
        return get_dashboard_url()
    except Exception:  # noqa: BLE001 - only a hint is lost
        return None


def token_auth_on() -> bool:
    """Whether this driver runs with Ray's token authentication (``RAY_AUTH_MODE``; Ray 2.61
    turns it on unless set to ``disabled``, and a client must match its cluster)."""
    try:
        from ray._private.authentication.authentication_utils import is_token_auth_enabled  # optional
    except ImportError:  # a Ray without token authentication
        return False
    return is_token_auth_enabled()


def dashboard_hint(url: str | None, auth: bool) -> str | None:
    """The line that says where the dashboard is and, with token authentication, how to
    get the token its "Authentication Token Required" dialog asks for. The token itself
    is never read: only where it is kept."""
    if not url:
        return None
    if not url.startswith(("http://", "https://")):
        url = f"http://{url}"
    text = f"Ray dashboard: {url}"
    if auth:
        if os.environ.get("RAY_AUTH_TOKEN"):
            where = "this shell's $RAY_AUTH_TOKEN"
        else:
            where = os.environ.get("RAY_AUTH_TOKEN_PATH") or "~/.ray/auth_token"
        text += (f" (token authentication is on: it asks for the token, which `ray get-auth-token` "
                 f"prints on the head node; here it is in {where})")
    return text


def say_dashboard(url: str | None) -> None:
    hint = dashboard_hint(url, token_auth_on())
    if hint:
        print(f"[byot_ray] {hint}", flush=True)


def alive_nodes() -> list[dict[str, float]]:
    import ray  # deferred (see connect_ray)

    return [n["Resources"] for n in ray.nodes() if n.get("Alive")]
