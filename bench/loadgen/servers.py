"""Server control: a `drift serve` (or an echo ceiling) on a free port, until ready."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx

TOKEN = "bench-load-admin-token"


def free_port() -> int:
    """A TCP port that is free right now on 127.0.0.1."""
    return free_ports(1)[0]


def free_ports(n: int) -> list[int]:
    """`n` distinct TCP ports that are free right now on 127.0.0.1."""
    with contextlib.ExitStack() as stack:
        sockets = [stack.enter_context(socket.socket()) for _ in range(n)]
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in sockets]


@dataclass
class Server:
    """A server under test: its base URL, process, and (drift only) database."""

    base: str
    proc: subprocess.Popen
    database_url: str | None = None
    token: str = TOKEN
    processes: int = 1  # API processes (DRIFT_PROCESSES); /metrics is one process's
    #: the data plane's base URL (drift serve's --stream-port), when it runs one
    stream_base: str | None = None
    #: where the load's streams go: "api" (the API port) or "dataplane"
    port: str = "api"

    @property
    def ws_base(self) -> str:
        """ws://… of the port the streams go to."""
        base = self.stream_base if self.port == "dataplane" else self.base
        return base.replace("http://", "ws://")

    def via(self, port: str) -> Server:
        """This server with its streams sent to `port` ("api" or "dataplane")."""
        if port == "dataplane" and self.stream_base is None:
            raise ValueError("this server runs no data plane")
        return dataclasses.replace(self, port=port)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def headers(self) -> dict:
        return {"Authorization": f"Bearer {self.token}"}

    def train_device(self, serial: str, n_runs: int = 9, seed: int = 0) -> int:
        """Upload `n_runs` simulated paper-sized runs and train; returns the version."""
        from models.simulate import simulate_runs

        with httpx.Client(base_url=self.base, headers=self.headers(), timeout=120) as c:
            for run in simulate_runs(n_runs=n_runs, seed=seed):
                c.post(
                    f"/v1/devices/{serial}/runs",
                    json={
                        "t_s": run.t_s.tolist(),
                        "unit": "mg",
                        "axes": {"x": run.axes["x"].tolist()},
                        "reference": {"x": run.reference_mg["x"]},
                    },
                ).raise_for_status()
            r = c.post(f"/v1/devices/{serial}/models?wait=true", json={})
            if r.status_code != 201:
                raise RuntimeError(f"training failed: HTTP {r.status_code} {r.text[:300]}")
            return int(r.json()["version"])

    def load_model(self, serial: str, version: int):
        """The DriftModel of (serial, version), read from the server's database."""
        from sqlalchemy import create_engine, text

        from models.drift import DriftModel

        engine = create_engine(self.database_url)
        try:
            with engine.connect() as con:
                blob = con.execute(
                    text(
                        "select mv.artifact from model_versions mv join devices d"
                        " on d.id = mv.device_id where d.serial = :s and mv.version = :v"
                    ),
                    {"s": serial, "v": version},
                ).scalar_one()
        finally:
            engine.dispose()
        return DriftModel.from_bytes(bytes(blob)).prepare()


#: The ASGI servers the same app runs under in the server comparison
#: (bench/bench_servers.py): the arguments after `python -m`, with the options of
#: `drift serve` (service/cli/main.py: permessage-deflate off, no access log).
_UVICORN = ["uvicorn", "service.cli.main:serve_app", "--factory", "--no-access-log"]
ASGI_SERVERS: dict[str, list[str]] = {
    "uvicorn/websockets": [*_UVICORN, "--ws", "websockets", "--ws-per-message-deflate", "false"],
    "uvicorn/websockets-sansio": [
        *_UVICORN,
        "--ws",
        "websockets-sansio",
        "--ws-per-message-deflate",
        "false",
    ],
    "uvicorn/wsproto": [*_UVICORN, "--ws", "wsproto", "--ws-per-message-deflate", "false"],
    "granian": [
        "granian",
        "--interface",
        "asgi",
        "--factory",
        "service.cli.main:serve_app",
        "--loop",
        "uvloop",
        "--no-access-log",
    ],
}


#: The entry of ASGI_SERVERS that `drift serve` runs (service/cli/main.py UVICORN_OPTIONS).
DRIFT_SERVE = "uvicorn/websockets-sansio"


def _server_command(server: str, port: int) -> list[str]:
    """`python -m <server> …` on 127.0.0.1:`port` (KeyError for an unknown name)."""
    args = ASGI_SERVERS[server]
    return [sys.executable, "-m", *args, "--host", "127.0.0.1", "--port", str(port)]


def _wait_ready(base: str, proc: subprocess.Popen, path: str, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(base + path, timeout=1).status_code < 500:
                return
        time.sleep(0.1)
    raise RuntimeError("server did not become ready")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@contextlib.contextmanager
def drift_server(
    workdir: Path | str,
    *,
    database_url: str | None = None,
    env: dict | None = None,
    uvicorn_args: list[str] | None = None,
    server: str | None = None,
    log_path: Path | str | None = None,
) -> Iterator[Server]:
    """A real `drift serve` on a free port (temp SQLite unless `database_url`).

    `server`: the same app under another ASGI server instead (a name of ASGI_SERVERS),
    after `drift migrate`. `uvicorn_args` (experiments only): drift serve's uvicorn command
    with these options added.
    """
    port, stream_port = free_ports(2)
    url = database_url or f"sqlite:///{Path(workdir) / 'load.db'}"
    full_env = {
        **os.environ,
        "DRIFT_DATABASE_URL": url,
        "DRIFT_ADMIN_TOKEN": TOKEN,
        "DRIFT_LOG_LEVEL": "WARNING",
        "DRIFT_MAX_STREAMS": "5000",
        "DRIFT_MAX_STREAMS_PER_KEY": "5000",
        **(env or {}),  # over the defaults above
    }
    bindir = Path(sys.executable).parent
    if server is None and uvicorn_args is None:
        cmd = [str(bindir / "drift"), "serve", "--host", "127.0.0.1", "--port", str(port)]
        cmd += ["--stream-port", str(stream_port)]
        stream_base = f"http://127.0.0.1:{stream_port}"
    else:  # another server, or drift serve's with extra options (the last one given wins)
        subprocess.run([str(bindir / "drift"), "migrate"], env=full_env, check=True)
        cmd = _server_command(server or DRIFT_SERVE, port) + (uvicorn_args or [])
        stream_base = None
    out = open(log_path, "ab") if log_path else subprocess.DEVNULL  # noqa: SIM115
    proc = subprocess.Popen(cmd, env=full_env, stdout=out, stderr=out)
    base = f"http://127.0.0.1:{port}"
    try:
        _wait_ready(base, proc, "/readyz")
        processes = int(full_env.get("DRIFT_PROCESSES", "1"))
        yield Server(base, proc, url, processes=processes, stream_base=stream_base)
    finally:
        _stop(proc)
        if log_path:
            out.close()


@contextlib.contextmanager
def echo_server(extra_args: list[str] | None = None) -> Iterator[Server]:
    """bench/echo_server.py on a free port: the Starlette echo under uvicorn with `drift
    serve`'s settings, or with `["--stack", "picows"]` the picows echo (the data plane's
    WebSocket stack on the same event loop)."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.echo_server", "--port", str(port), *(extra_args or [])],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        _wait_ready(base, proc, "/")
        yield Server(base, proc)
    finally:
        _stop(proc)
