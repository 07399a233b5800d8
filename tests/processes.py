"""Real `drift serve` and `drift worker` processes for tests: one way to start them, wait
until they are healthy, and stop them."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx

from bench.loadgen.servers import free_port, free_ports  # noqa: F401 - free_port for the tests

ADMIN_TOKEN = "test-admin-token"


def drift_command() -> list[str]:
    """The `drift` executable next to this Python (or `python -m service.cli`)."""
    exe = Path(sys.executable).with_name("drift")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("drift")
    return [found] if found else [sys.executable, "-m", "service.cli"]


def wait_until(predicate: Callable[[], object], timeout: float, what: str, step: float = 0.05):
    """Poll `predicate` until it returns something truthy; AssertionError after `timeout`."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(step)


def drift_env(database_url: str, **settings) -> dict[str, str]:
    """The environment of a drift process: this one's, the database, the admin token, and
    settings given by name without the DRIFT_ prefix (e.g. job_lease_s=2)."""
    env = {
        **os.environ,
        "DRIFT_DATABASE_URL": database_url,
        "DRIFT_ADMIN_TOKEN": ADMIN_TOKEN,
        "PYTHONUNBUFFERED": "1",
    }
    env.update({f"DRIFT_{k.upper()}": str(v) for k, v in settings.items()})
    return env


class LoggedProcess:
    """A child process whose stdout and stderr go to a log file, stopped by SIGTERM (then
    SIGKILL after `timeout`)."""

    def __init__(self, command: list[str], env: dict[str, str], log_path: Path) -> None:
        self.log_path = log_path
        self._log = open(log_path, "ab")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(command, env=env, stdout=self._log, stderr=subprocess.STDOUT)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def check_running(self, what: object) -> None:
        """RuntimeError with the log when the process has exited (while waiting for it)."""
        if self.proc.poll() is not None:
            raise RuntimeError(f"{what} exited {self.proc.returncode}:\n{self.log()}")

    def stop(self, timeout: float = 15.0) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


class Proc(LoggedProcess):
    """A `drift serve` or `drift worker` child process with its log file."""

    def __init__(
        self,
        args: list[str],
        env: dict[str, str],
        log_path: Path,
        url: str | None,
        stream_url: str | None = None,
    ):
        self.args, self.env, self.url = args, env, url
        #: the data plane's base URL (http://…, like `url`), when it runs one
        self.stream_url = stream_url
        self.db_url = env["DRIFT_DATABASE_URL"]
        super().__init__([*drift_command(), *args], env, log_path)

    @classmethod
    def serve(cls, workdir: Path, name: str, database_url: str | None = None, **settings) -> Proc:
        """`drift serve` on a free port, and its data plane on another; on `database_url`,
        else its own SQLite file `workdir/<name>.db`."""
        port, stream_port = free_ports(2)
        env = drift_env(database_url or f"sqlite:///{workdir / f'{name}.db'}", **settings)
        args = ["serve", "--host", "127.0.0.1", "--port", str(port)]
        args += ["--stream-port", str(stream_port)]
        return cls(
            args,
            env,
            workdir / f"{name}-serve.log",
            f"http://127.0.0.1:{port}",
            f"http://127.0.0.1:{stream_port}",
        )

    @classmethod
    def worker(cls, workdir: Path, name: str, database_url: str, **settings) -> Proc:
        """`drift worker` on `database_url` (PostgreSQL: the API runs no worker of its own)."""
        env = drift_env(database_url, **settings)
        return cls(["worker"], env, workdir / f"{name}-worker.log", None)

    def base(self, port: str) -> str:
        """The base URL that answers streams on `port`: "api" or "dataplane"
        (tests/streams.py PORTS)."""
        if port == "api":
            return self.url
        if port == "dataplane" and self.stream_url is not None:
            return self.stream_url
        raise ValueError(f"no {port!r} port here")

    def wait_healthy(self, timeout: float = 40.0) -> None:
        def healthy() -> bool:
            self.check_running(self.args)
            try:
                return httpx.get(self.url + "/healthz", timeout=1).status_code == 200
            except httpx.HTTPError:
                return False

        wait_until(healthy, timeout, f"{self.args} to become healthy", step=0.1)

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, sig)


@contextlib.contextmanager
def drift_serve_process(workdir: Path, **settings) -> Iterator[dict]:
    """A real `drift serve` on a free port with a SQLite DB in `workdir`, until healthy.

    Yields {"url", "database_url", "env", "log_path"}; the process is stopped on exit.
    """
    proc = Proc.serve(workdir, "live", **settings)
    try:
        proc.wait_healthy(timeout=30)
        yield {
            "url": proc.url,
            "stream_url": proc.stream_url,
            "database_url": proc.db_url,
            "env": proc.env,
            "log_path": proc.log_path,
        }
    finally:
        proc.stop(timeout=10)
