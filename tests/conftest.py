"""Shared fixtures: reference-data paths, and the simulator started as a real process."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def reference_dir() -> Path:
    """The shared reference data (VideoRay's golden packets, the MCAP conformance suite): where
    $ROVLOG_REFERENCE says; else ``shared/reference`` beside the repository (as CI lays it), or beside
    the checkout a local clone was made from (``git clone . /tmp/x`` to try a clean tree)."""
    env = os.environ.get("ROVLOG_REFERENCE")
    if env:
        return Path(env)
    beside = REPO.parent / "shared" / "reference"
    if beside.is_dir():
        return beside
    origin = _local_origin()
    if origin is not None and (origin.parent / "shared" / "reference").is_dir():
        return origin.parent / "shared" / "reference"
    return beside


def _local_origin() -> Path | None:
    """The checkout this one was cloned from, when that is a directory on this machine."""
    try:
        url = subprocess.run(["git", "-C", str(REPO), "config", "--get", "remote.origin.url"],
                             capture_output=True, text=True, timeout=10).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    path = Path(url.removeprefix("file://")) if url else None
    return path.resolve() if path is not None and path.is_dir() else None


def pytest_sessionstart(session: pytest.Session) -> None:
    """Without the reference data the protocol and log-format tests cannot run: one line, before collection."""
    path = reference_dir()
    if not (path / "videoray").is_dir():
        pytest.exit(f"reference data not found at {path}: lay shared/ beside the clone, or set ROVLOG_REFERENCE",
                    returncode=2)  # fmt: skip


@pytest.fixture(scope="session", autouse=True)
def _no_users_hash_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """The SHA-256s of the logs the session's wider fixtures record (a module's ``rovlog run`` dive, made
    before any test's own cache is set) go to a directory of the session's, never to the user's cache."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROVLOG_HASH_CACHE", str(tmp_path_factory.mktemp("session-hash-cache")))
        yield


@pytest.fixture(autouse=True)
def _own_hash_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test's ``rovlog replay`` (in process or as a subprocess) keeps its inputs' SHA-256s in a
    directory of its own, not in the user's cache, so that no test sees another's."""
    monkeypatch.setenv("ROVLOG_HASH_CACHE", str(tmp_path_factory.mktemp("hash-cache")))


@pytest.fixture(scope="session")
def reference() -> Path:
    return reference_dir()


class SimProcess:
    """``rovlog sim`` running as a real process, with the endpoints it announced."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rovlog.cli", "sim", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "RERUN_TELEMETRY_ENABLED": "false"},
        )
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            err = self.proc.stderr.read() if self.proc.stderr else ""
            raise RuntimeError(f"simulator did not start: {err}")
        self.announce = json.loads(line)
        self.link: str = self.announce["link"]
        self.camera: str = self.announce["camera"]
        self.truth: str = self.announce["truth"]
        self.protocol: str = self.announce["protocol"]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


@pytest.fixture
def sim_factory() -> Iterator[type[SimProcess]]:
    started: list[SimProcess] = []

    class Factory(SimProcess):
        def __init__(self, *args: str) -> None:
            super().__init__(*args)
            started.append(self)

    yield Factory
    for s in started:
        s.stop()


@pytest.fixture
def sim(sim_factory: type[SimProcess]) -> SimProcess:
    return sim_factory("--seed", "3")


def limited_to(n_bytes: int) -> Callable[[], None]:
    """For a child process (``preexec_fn``): the files it writes end at ``n_bytes`` (RLIMIT_FSIZE: a write
    past it fails with EFBIG, as one to a full disk fails with ENOSPC), with SIGXFSZ ignored so that the
    failed write is what it meets."""

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (n_bytes, n_bytes))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    return limit
