"""Joining a Ray cluster, shared by ``agrivln eval --ray`` and ``agrivln world generate --ray``.

Ray is an optional dependency (the ``ray`` extra); it loads only here, when asked for.

Joining a cluster that is not there is bounded: ``ray.init(address=...)`` itself retries for
about 13 minutes (20 tries of its GCS client, each up to 40 s) against an address where nothing
listens, and Ray's own knobs for it (``RAY_gcs_rpc_server_reconnect_timeout_s`` ...) end the
process from C++ with a traceback of Ray's. So before ``ray.init``, the address is asked
first whether anything listens there (a TCP connection, ``connect_timeout_s()``), then whether
what listens answers as a Ray head does (gRPC: an HTTP/2 server's first frame, in the same
time); either failing is one sentence naming the address and the fix.

``auto`` is resolved here as Ray resolves it first, from the address file ``ray start`` leaves
in Ray's temp folder (``ray_temp_folder``): a file left by a cluster that has stopped would
otherwise send ``ray.init`` into the same minutes of retries, so the address it names is
probed as above and a dead one refused, naming the file. With no address at all a local
cluster is started (``ray.init(address="local")``), whatever such a file names. Before a
local cluster starts, Ray's temp folder must be writable (``check_temp_folder``): Ray's own
``OSError`` would otherwise read as a problem of the run folder.
"""

from __future__ import annotations

import os
import socket
import sys
import tempfile
from pathlib import Path
from typing import Any, NamedTuple

RAY_HINT = "pip install 'agrivln[ray]'"
"""How to install what ``--ray`` needs."""
CONNECT_TIMEOUT_S = 5.0
"""How long joining a cluster at an address may take before it is refused, by default."""
CONNECT_TIMEOUT_ENV = "AGRIVLN_RAY_CONNECT_TIMEOUT_S"
"""The environment variable that sets another bound (seconds, 0.1 to 600)."""


ADDRESS_FILE = "ray_current_cluster"
"""The file in Ray's temp folder where ``ray start`` records its cluster's address (what
``auto`` joins)."""
SOCKET_PATH_MAX = 107
"""The longest path of a Unix socket on Linux, in bytes (Ray's sockets lie in its temp
folder)."""
SOCKET_TAIL = len("/session_2026-12-21_08-40-00_123456_1234567/sockets/plasma_store")
"""What Ray adds to its temp folder for its longest socket's path (a session's folder)."""


class ClusterError(RuntimeError):
    """``--ray`` cannot join a cluster; the message is one sentence saying why and the fix."""


class RayMissingError(ClusterError):
    """``--ray`` was asked for but Ray is not installed; the message says how to install it."""


class ClusterUnreachableError(ClusterError):
    """No Ray cluster answers at the address given; the message names it and the fix."""


def import_ray() -> Any:
    """The ``ray`` module.

    Raises:
        RayMissingError: Ray is not installed (the message names the extra).
    """
    try:
        import ray
    except ImportError:
        raise RayMissingError(f"--ray needs Ray, which is not installed: {RAY_HINT}") from None
    return ray


def connect_timeout_s() -> float:
    """The bound on joining a cluster: ``AGRIVLN_RAY_CONNECT_TIMEOUT_S``, else
    ``CONNECT_TIMEOUT_S``.

    Raises:
        ClusterError: the variable is not a number of seconds from 0.1 to 600.
    """
    raw = os.environ.get(CONNECT_TIMEOUT_ENV)
    if raw is None or not raw.strip():
        return CONNECT_TIMEOUT_S
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not 0.1 <= value <= 600:
        raise ClusterError(
            f"{CONNECT_TIMEOUT_ENV}={raw!r} must be a number of seconds from 0.1 to 600 "
            f"(unset, {CONNECT_TIMEOUT_S:g})"
        )
    return value


def split_address(address: str, source: str = "--ray-address") -> tuple[str, int] | None:
    """``host`` and ``port`` of a Ray address (``host:port``, ``[v6]:port``, ``ray://host:port``),
    or ``None`` for ``auto`` and ``local`` (Ray resolves those).

    Raises:
        ClusterError: an address without a port, or a port that is not one.
    """
    text = address.strip()
    if text in ("auto", "local"):
        return None
    if "://" in text:
        text = text.split("://", 1)[1]
    text = text.rstrip("/")
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ClusterError(
            f"{_named(address, source)}: not a Ray address; give HOST:PORT of the head (the port "
            "`ray start --head` printed, 6379 by default), ray://HOST:10001 for Ray Client, or "
            "auto"
        )
    return host, int(port)


def _named(address: str, source: str) -> str:
    """The address as the user gave it: ``--ray-address X`` or ``RAY_ADDRESS=X``."""
    return f"{source}={address}" if source.isupper() else f"{source} {address}"


def _refused(address: str, why: str, source: str) -> ClusterUnreachableError:
    return ClusterUnreachableError(
        f"{_named(address, source)}: {why}; start the cluster there (`ray start --head`) or give "
        "the address `ray start` printed (or auto, or leave --ray-address out for a local "
        f"cluster); {CONNECT_TIMEOUT_ENV} sets how long to wait"
    )


_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
"""A client's HTTP/2 connection preface and an empty SETTINGS frame (RFC 9113, 3.4)."""


def _speaks_grpc(sock: socket.socket, timeout_s: float) -> bool:
    """Whether the server on ``sock`` answers an HTTP/2 preface as gRPC servers do (Ray's GCS
    and Ray Client's server are gRPC): its first frame, within ``timeout_s``, is SETTINGS."""
    sock.settimeout(timeout_s)
    try:
        sock.sendall(_HTTP2_PREFACE)
        head = b""
        while len(head) < 9:
            chunk = sock.recv(9 - len(head))
            if not chunk:
                return False
            head += chunk
    except OSError:
        return False
    return head[3] == 4  # the frame type: SETTINGS


def _no_head(host: str, port: int, timeout: float) -> str | None:
    """Why no Ray head answers at ``host:port`` within about twice ``timeout`` (part of a
    sentence), or ``None`` when one does."""
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except TimeoutError:
        return f"no answer within {timeout:g} s"
    except socket.gaierror as exc:
        return f"unknown host {host} ({exc.strerror})"
    except OSError as exc:
        return f"nothing listens there ({exc.strerror or exc})"
    with sock:
        answered = _speaks_grpc(sock, timeout)
    if not answered:
        return f"something accepted the connection but no Ray head answered within {timeout:g} s"
    return None


def check_reachable(
    address: str, timeout_s: float | None = None, source: str = "--ray-address"
) -> None:
    """Refuse, within about twice ``timeout_s``, an address where no Ray cluster answers.

    Raises:
        ClusterError: nothing listens at ``address`` (or it cannot be resolved), or what
            listens there is not a Ray head answering (one sentence naming it and the fix).
    """
    timeout = connect_timeout_s() if timeout_s is None else timeout_s
    parsed = split_address(address, source)
    if parsed is None:
        return
    why = _no_head(*parsed, timeout)
    if why is not None:
        raise _refused(address, why, source)


class TempFolder(NamedTuple):
    """Ray's temp folder, and what named it."""

    folder: Path
    """The folder (``.../ray``): its sessions' sockets and logs, and the address file."""
    named_by: str
    """``RAY_TMPDIR``, ``TMPDIR``, or ``""`` for the system's default (``/tmp``)."""


def ray_temp_folder() -> TempFolder:
    """Ray's temp folder, chosen as Ray 2.x chooses it: ``$RAY_TMPDIR/ray``, else
    ``$TMPDIR/ray`` on Linux, else ``/tmp/ray``."""
    if "RAY_TMPDIR" in os.environ:
        return TempFolder(Path(os.environ["RAY_TMPDIR"]) / "ray", "RAY_TMPDIR")
    if sys.platform.startswith("linux") and "TMPDIR" in os.environ:
        return TempFolder(Path(os.environ["TMPDIR"]) / "ray", "TMPDIR")
    if sys.platform.startswith(("linux", "darwin")):
        return TempFolder(Path("/tmp/ray"), "")
    return TempFolder(Path(tempfile.gettempdir()) / "ray", "")


def _temp_named(temp: TempFolder) -> str:
    if temp.named_by:
        return f"{temp.named_by}={os.environ[temp.named_by]} (Ray's temp folder {temp.folder})"
    return f"Ray's temp folder {temp.folder}"


def check_temp_folder() -> None:
    """Refuse a local cluster whose temp folder Ray could not use: not writable (or not a
    folder), or so deep that Ray's socket paths would pass ``SOCKET_PATH_MAX``.

    Raises:
        ClusterError: one sentence naming the variable (``RAY_TMPDIR``) and the folder first,
            then the fix.
    """
    temp = ray_temp_folder()
    fix = (
        "set RAY_TMPDIR to a folder you can write, with a short path (for example "
        "RAY_TMPDIR=/tmp/$USER-ray)"
    )
    try:
        temp.folder.mkdir(parents=True, exist_ok=True)
        # A probe file that is gone when closed (no write in place: nothing to make atomic).
        with tempfile.TemporaryFile(prefix=".agrivln-probe-", dir=temp.folder):
            pass
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ClusterError(
            f"{_temp_named(temp)}: Ray cannot write its session files there ({why}); {fix}"
        ) from None
    length = len(os.fsencode(os.path.abspath(temp.folder))) + SOCKET_TAIL
    if length > SOCKET_PATH_MAX:
        raise ClusterError(
            f"{_temp_named(temp)}: too deep for Ray's sockets (their paths would be {length} "
            f"bytes, past the {SOCKET_PATH_MAX} a Unix socket's may have); {fix}"
        )


def _recorded_address(named: str) -> tuple[Path, str] | None:
    """The address file in Ray's temp folder and the address it names; ``None`` when there is
    no such file (Ray then looks for a cluster running here by its processes).

    Raises:
        ClusterError: the file cannot be read, or holds no address.
    """
    path = ray_temp_folder().folder / ADDRESS_FILE
    fix = f"delete {path}, or give --ray-address HOST:PORT of a cluster that runs"
    try:
        text = path.read_text(encoding="utf-8", errors="replace").strip()
    except FileNotFoundError:
        return None
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ClusterError(
            f"{named}: Ray's address file {path} cannot be read ({why}); {fix}"
        ) from None
    if not text:
        return None  # Ray reads an empty file as no address
    try:
        split_address(text)
    except ClusterError:
        raise ClusterError(
            f"{named}: Ray's address file {path} holds {text[:80]!r}, not HOST:PORT; {fix}"
        ) from None
    return path, text


def resolve_address(address: str | None, source: str = "--ray-address") -> str:
    """What ``ray.init`` is given for ``address`` (the user's, ``RAY_ADDRESS``'s or none),
    after the checks that bound the wait: ``local`` (start a cluster here) for none;
    for ``auto`` the address in Ray's address file when there is one and a Ray head answers
    there (else ``auto``: Ray finds a cluster running here, or says none does); any other
    address as given, once a Ray head answers there.

    Raises:
        ClusterError: nothing answers at the address, or at the one Ray's address file
            names (a cluster that has stopped left it): one sentence naming it and the fix.
    """
    if address is None or address.strip() == "local":
        return "local"
    if address.strip() != "auto":
        check_reachable(address, source=source)
        return address
    named = _named(address, source)
    recorded = _recorded_address(named)
    if recorded is None:
        return address
    path, target = recorded
    host, port = split_address(target) or ("", 0)
    timeout = connect_timeout_s()
    why = _no_head(host, port, timeout)
    if why is not None:
        raise ClusterUnreachableError(
            f"{named}: Ray's address file {path} names {target}, where {why}, as a cluster "
            f"that has stopped leaves it; start a cluster (`ray start --head`), give "
            f"--ray-address HOST:PORT of one that runs, or delete {path} (or leave "
            f"--ray-address out for a local cluster); {CONNECT_TIMEOUT_ENV} sets how long to "
            "wait"
        )
    return target


def join_cluster(address: str | None) -> Any:
    """Join the cluster at ``address`` (else ``RAY_ADDRESS``), or start a local one; a
    process already connected stays on its cluster.

    Args:
        address: ``--ray-address`` (``None``: ``RAY_ADDRESS``, else a local cluster, even
            when Ray's address file names one: ``auto`` joins that).

    Returns:
        The ``ray`` module, initialised.

    Raises:
        RayMissingError: Ray is not installed.
        ClusterError: no Ray cluster answers at the address (``resolve_address``), or a
            local cluster's temp folder cannot be used (``check_temp_folder``).
    """
    ray = import_ray()
    if not ray.is_initialized():
        source = "--ray-address" if address else "RAY_ADDRESS"
        address = address or os.environ.get("RAY_ADDRESS") or None
        target = resolve_address(address, source)
        # Ray's own warnings (a resource request no node can meet, a worker that died) reach
        # the user through the driver's output.
        kwargs: dict[str, Any] = {"address": target, "log_to_driver": True}
        if target == "local":
            check_temp_folder()
            kwargs["include_dashboard"] = False
        try:
            ray.init(**kwargs)
        except ConnectionError as exc:
            # "auto" with no cluster running here, among others: Ray's own sentence.
            raise ClusterError(f"{_named(str(address), source)}: {exc}") from None
    return ray


__all__ = [
    "ADDRESS_FILE",
    "CONNECT_TIMEOUT_ENV",
    "CONNECT_TIMEOUT_S",
    "RAY_HINT",
    "ClusterError",
    "ClusterUnreachableError",
    "RayMissingError",
    "TempFolder",
    "check_reachable",
    "check_temp_folder",
    "connect_timeout_s",
    "import_ray",
    "join_cluster",
    "ray_temp_folder",
    "resolve_address",
    "split_address",
]
