"""
A throw-away PostgreSQL server for tests: ``initdb`` into a temp folder, ``pg_ctl start`` on a free port,
stopped and deleted afterwards. Nothing needs to be running beforehand.

``initdb`` refuses to run as root, so as root the cluster belongs to the ``postgres`` user (or ``nobody``)
and the server binaries run through ``runuser``. The fixture skips only when the binaries are absent, and
not even then under ``SB3_CEM_REQUIRE_POSTGRES=1`` (set by ``.ci/run``): there a missing server fails the tests.
"""

import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

REQUIRED = os.environ.get("SB3_CEM_REQUIRE_POSTGRES") == "1"
PG_BIN_DIRS = [Path("/usr/lib/postgresql/15/bin"), *sorted(Path("/usr/lib/postgresql").glob("*/bin"), reverse=True)]


def find_pg_bin() -> Path | None:
    """
    :return: a folder holding ``initdb`` and ``pg_ctl`` (PostgreSQL 15 first), or None
    """
    for folder in PG_BIN_DIRS:
        if (folder / "initdb").is_file() and (folder / "pg_ctl").is_file():
            return folder
    on_path = shutil.which("initdb")
    return Path(on_path).parent if on_path and shutil.which("pg_ctl") else None


def server_user() -> str | None:
    """
    :return: the unprivileged user to run the server as when we are root, None when we aren't root
    """
    if os.geteuid() != 0:
        return None
    for name in ("postgres", "nobody"):
        try:
            pwd.getpwnam(name)
        except KeyError:
            continue
        return name
    skip_unless_required("running as root and neither a 'postgres' nor a 'nobody' user exists to run PostgreSQL")
    return None


def skip_unless_required(reason: str) -> None:
    """
    :param reason: why PostgreSQL can't run here
    :raises pytest.fail.Exception: under ``SB3_CEM_REQUIRE_POSTGRES=1``; otherwise the test is skipped
    """
    if REQUIRED:
        pytest.fail(f"SB3_CEM_REQUIRE_POSTGRES=1 but {reason}")
    pytest.skip(reason)


def free_port() -> int:
    """:return: a TCP port that was free a moment ago"""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="session")
def postgres_url() -> Iterator[str]:
    """
    Start a PostgreSQL cluster for the test session.

    :return: its SQLAlchemy URL (psycopg2 driver, superuser ``postgres``, trust authentication, database
        ``postgres``)
    """
    pg_bin = find_pg_bin()
    if pg_bin is None:
        skip_unless_required("PostgreSQL server binaries (initdb, pg_ctl) not found")
    user = server_user()
    root = Path(tempfile.mkdtemp(prefix="sb3_cem_pg_"))
    data, log = root / "data", root / "server.log"
    if user is not None:
        info = pwd.getpwnam(user)
        os.chown(root, info.pw_uid, info.pw_gid)
    prefix = ["runuser", "-u", user, "--"] if user is not None else []

    def pg(*args: str, **kwargs) -> subprocess.CompletedProcess:
        return subprocess.run([*prefix, *args], capture_output=True, text=True, timeout=120, **kwargs)

    result = pg(str(pg_bin / "initdb"), "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8", "--no-sync")
    if result.returncode != 0:
        shutil.rmtree(root, ignore_errors=True)
        pytest.fail(f"initdb failed: {result.stderr.strip()}")
    port = free_port()
    options = f"-p {port} -k {root} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=50"
    result = pg(str(pg_bin / "pg_ctl"), "-D", str(data), "-l", str(log), "-o", options, "-w", "-t", "60", "start")
    if result.returncode != 0:
        server_log = log.read_text() if log.exists() else ""
        shutil.rmtree(root, ignore_errors=True)
        pytest.fail(f"pg_ctl start failed: {result.stderr.strip()} {server_log[-2000:]}")
    try:
        yield f"postgresql+psycopg2://postgres@127.0.0.1:{port}/postgres"
    finally:
        pg(str(pg_bin / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop")
        shutil.rmtree(root, ignore_errors=True)
