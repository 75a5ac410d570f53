"""``--ray-address`` where no Ray cluster answers: refused in seconds with one sentence naming
the address and the fix, exit 2, nothing written (``ray.init`` alone retries for minutes).
``auto`` with the address file a stopped cluster left (a real one's) is refused the same way,
naming the file; with no address a local cluster starts whatever the file names. The address
parsing and the bound's variable are checked without Ray."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest

import factory
from agrivln._cluster import (
    ADDRESS_FILE,
    CONNECT_TIMEOUT_ENV,
    CONNECT_TIMEOUT_S,
    ClusterError,
    ClusterUnreachableError,
    connect_timeout_s,
    resolve_address,
    split_address,
)

_CLI = "import sys; from agrivln.cli import main; sys.argv[0] = 'agrivln'; main()"


def _closed_port() -> tuple[socket.socket, int]:
    """A port bound by this process and not listened on: a connection to it is refused, and
    no other process can take it while the socket lives."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    return sock, sock.getsockname()[1]


def _run(*args: str, timeout_s: float = 5.0, **env_vars: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, OPENAI_API_KEY="test-key")
    env.pop("RAY_ADDRESS", None)
    env[CONNECT_TIMEOUT_ENV] = str(timeout_s)
    env.update(env_vars)
    return subprocess.run(
        [sys.executable, "-c", _CLI, *args], env=env, capture_output=True, text=True, timeout=300
    )


@pytest.fixture
def ray_tmpdir(monkeypatch):
    """A short RAY_TMPDIR of the test's own (Ray's socket paths lie under it, and the
    address file its clusters leave), so no other Ray on this machine is touched."""
    folder = Path(tempfile.mkdtemp(prefix="agrivln-rt-", dir="/tmp"))
    monkeypatch.setenv("RAY_TMPDIR", str(folder))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


_STOPPED_CLUSTER = textwrap.dedent(
    """
    import json, sys
    from ray.cluster_utils import Cluster
    from ray._common.utils import get_ray_address_file
    cluster = Cluster(initialize_head=True, connect=False,
                      head_node_args={"num_cpus": 0, "include_dashboard": False})
    path = get_ray_address_file(None)
    with open(path) as f:
        written = f.read()
    cluster.shutdown()
    print(json.dumps({"file": path, "address": written}))
    """
)


def _stopped_cluster_address(env: dict[str, str]) -> tuple[Path, str]:
    """Start a real Ray head (``ray.cluster_utils.Cluster``, which writes Ray's address file as
    ``ray start`` does), stop it, and put its address file back as a cluster that died
    without ``ray stop`` leaves it: the file, and the address of a head that is gone."""
    done = subprocess.run(
        [sys.executable, "-c", _STOPPED_CLUSTER],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    left = json.loads(done.stdout.strip().splitlines()[-1])
    path = Path(left["file"])
    assert not path.exists()  # a clean stop removes it
    path.write_text(left["address"])
    return path, left["address"].strip()


@pytest.mark.timeout(240)
def test_an_address_where_nothing_listens_is_refused_at_once(tmp_path):
    """eval and world generate: one sentence naming the address, what is wrong and the fix,
    exit 2, no run folder. Before the probe, eval waited on Ray's own retries (over 40 s
    measured, about 13 minutes in all)."""
    pytest.importorskip("ray")
    root = factory.write_dataset(tmp_path / "ds")
    sock, port = _closed_port()
    with sock:
        address = f"127.0.0.1:{port}"
        out = tmp_path / "run"
        done = _run("eval", "--dataset", str(root), "--method", "random", "--out", str(out),
                    "--ray-address", address)  # fmt: skip
        assert done.returncode == 2, done.stderr
        assert f"error: --ray-address {address}: nothing listens there" in done.stderr
        assert "ray start --head" in done.stderr and CONNECT_TIMEOUT_ENV in done.stderr
        assert "Traceback" not in done.stderr
        assert not out.exists()
        synth = tmp_path / "synth"
        done = _run("world", "generate", "--out", str(synth), "--episodes", "1",
                    "--ray-address", address)  # fmt: skip
        assert done.returncode == 2, done.stderr
        assert f"--ray-address {address}: nothing listens there" in done.stderr


@pytest.mark.timeout(240)
def test_a_listener_that_is_not_ray_is_refused_within_the_bound(tmp_path):
    """Something accepts the connection but no Ray head answers (a port taken by another
    program, a head frozen): refused once the bound (here 1 s) has passed."""
    pytest.importorskip("ray")
    root = factory.write_dataset(tmp_path / "ds")
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(8)
        address = f"127.0.0.1:{listener.getsockname()[1]}"
        done = _run("eval", "--dataset", str(root), "--method", "random",
                    "--out", str(tmp_path / "run"), "--ray-address", address, timeout_s=1)  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert (
        f"error: --ray-address {address}: something accepted the connection but no Ray head "
        "answered within 1 s" in done.stderr
    )
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("address", "parsed"),
    [
        ("10.0.0.5:6379", ("10.0.0.5", 6379)),
        ("head.example:6380", ("head.example", 6380)),
        ("[::1]:6379", ("::1", 6379)),
        ("ray://head:10001", ("head", 10001)),
        ("auto", None),
        ("local", None),
    ],
)
def test_ray_addresses_are_split_into_host_and_port(address, parsed):
    assert split_address(address) == parsed


@pytest.mark.parametrize("address", ["head", "head:", "head:port", ":6379", "head:70000"])
def test_an_address_without_a_port_is_refused_with_the_forms_that_work(address):
    with pytest.raises(ClusterError, match=rf"--ray-address {address}: not a Ray address; give"):
        split_address(address)


def test_the_connect_bound_is_read_from_its_variable(monkeypatch):
    monkeypatch.delenv(CONNECT_TIMEOUT_ENV, raising=False)
    assert connect_timeout_s() == CONNECT_TIMEOUT_S
    monkeypatch.setenv(CONNECT_TIMEOUT_ENV, "2.5")
    assert connect_timeout_s() == 2.5
    for bad in ("0", "-1", "nan", "inf", "soon", "601"):
        monkeypatch.setenv(CONNECT_TIMEOUT_ENV, bad)
        with pytest.raises(ClusterError, match=rf"{CONNECT_TIMEOUT_ENV}='{bad}' must be"):
            connect_timeout_s()


def test_an_address_from_the_environment_is_named_as_such():
    """RAY_ADDRESS (no --ray-address) is named as the variable, so the user knows what to fix."""
    with pytest.raises(ClusterError, match=r"^RAY_ADDRESS=head: not a Ray address"):
        split_address("head", "RAY_ADDRESS")


@pytest.mark.timeout(420)
def test_auto_with_the_address_file_of_a_stopped_cluster_is_refused_in_seconds(
    tmp_path, ray_tmpdir
):
    """A real head's address file, left after the head stopped: ``--ray-address auto`` (and
    ``RAY_ADDRESS=auto``) is refused with one sentence naming the file, the address and the
    fixes, exit 2, no run folder; ``ray.init`` alone retries there for about 13 minutes."""
    pytest.importorskip("ray")
    path, address = _stopped_cluster_address(dict(os.environ))
    assert path.parent == ray_tmpdir / "ray"
    root = factory.write_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    begun = time.monotonic()
    done = _run("eval", "--dataset", str(root), "--method", "random", "--out", str(out),
                "--ray-address", "auto")  # fmt: skip
    took = time.monotonic() - begun
    assert done.returncode == 2, done.stderr[-3000:]
    assert f"error: --ray-address auto: Ray's address file {path} names {address}, where " in (
        done.stderr
    )
    assert "as a cluster that has stopped leaves it; start a cluster (`ray start --head`)" in (
        done.stderr
    )
    assert f"or delete {path}" in done.stderr and "Traceback" not in done.stderr
    assert not out.exists()
    assert took < 120, took  # one probe of 5 s at most, beside Python's and Ray's imports
    done = _run("world", "generate", "--out", str(tmp_path / "synth"), "--episodes", "1",
                "--ray", RAY_ADDRESS="auto")  # fmt: skip
    assert done.returncode == 2, done.stderr[-3000:]
    assert f"error: RAY_ADDRESS=auto: Ray's address file {path} names {address}" in done.stderr


def test_no_address_starts_a_local_cluster_whatever_the_address_file_names(ray_tmpdir):
    """With neither --ray-address nor RAY_ADDRESS, ``ray.init`` is told ``local``: Ray would
    otherwise join the cluster its address file names, a dead one included."""
    sock, port = _closed_port()
    with sock:
        (ray_tmpdir / "ray").mkdir()
        (ray_tmpdir / "ray" / ADDRESS_FILE).write_text(f"127.0.0.1:{port}")
        assert resolve_address(None) == "local"
        assert resolve_address("local") == "local"
        with pytest.raises(ClusterUnreachableError, match=r"names 127\.0\.0\.1:\d+, where nothing"):
            resolve_address("auto")


def test_auto_without_an_address_file_is_left_to_ray(ray_tmpdir):
    """No file (or an empty one): Ray looks for a cluster running on this machine itself."""
    assert resolve_address("auto") == "auto"
    (ray_tmpdir / "ray").mkdir()
    (ray_tmpdir / "ray" / ADDRESS_FILE).write_text("\n")
    assert resolve_address("auto") == "auto"


@pytest.mark.parametrize("content", ["garbage", "head:", "10.0.0.1:99999"])
def test_an_address_file_without_an_address_is_named(ray_tmpdir, content):
    (ray_tmpdir / "ray").mkdir()
    path = ray_tmpdir / "ray" / ADDRESS_FILE
    path.write_text(content)
    with pytest.raises(ClusterError) as caught:
        resolve_address("auto", "RAY_ADDRESS")
    assert str(caught.value) == (
        f"RAY_ADDRESS=auto: Ray's address file {path} holds {content!r}, not HOST:PORT; "
        f"delete {path}, or give --ray-address HOST:PORT of a cluster that runs"
    )


def test_an_address_file_that_is_a_folder_is_named(ray_tmpdir):
    path = ray_tmpdir / "ray" / ADDRESS_FILE
    path.mkdir(parents=True)
    with pytest.raises(ClusterError, match=r"^--ray-address auto: Ray's address file .* cannot"):
        resolve_address("auto")


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_plain_ray_run_with_a_dead_address_file_runs_on_a_local_cluster(tmp_path, ray_tmpdir):
    """``--ray`` alone beside an address file that names a dead head: the run starts its own
    local cluster and finishes (before, ``ray.init()`` joined the file's address and retried
    there for minutes)."""
    pytest.importorskip("ray")
    sock, port = _closed_port()
    with sock:
        (ray_tmpdir / "ray").mkdir()
        (ray_tmpdir / "ray" / ADDRESS_FILE).write_text(f"127.0.0.1:{port}")
        root = factory.write_dataset(tmp_path / "ds")
        out = tmp_path / "run"
        done = _run("eval", "--dataset", str(root), "--method", "random", "--out", str(out),
                    "--ray", "--no-progress")  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    rows = (out / "results.jsonl").read_text().splitlines()
    assert len(rows) == 2
