"""HAProxy from Debian's package with the project's own config (deploy/haproxy.cfg), in
front of real `drift serve` replicas: find it, start it, ask its runtime API."""

from __future__ import annotations

import os
import shutil
import socket
from pathlib import Path

import httpx

from tests.processes import LoggedProcess, free_ports, wait_until
from tests.skips import unavailable

ROOT = Path(__file__).parents[1]
HAPROXY_CONFIG = ROOT / "deploy" / "haproxy.cfg"
#: The response header naming the replica that answered (set by the config).
REPLICA_HEADER = "X-Drift-Replica"
#: The config's server names, in the order of `balancer_env`'s replicas.
SERVERS = ("api-a", "api-b")


def haproxy_executable() -> str:
    """Debian's haproxy; outside CI a missing one skips the test (saying why), in CI it
    fails it (.ci/run installs it)."""
    debian = "/usr/sbin/haproxy"  # not on a non-root PATH
    found = shutil.which("haproxy") or (debian if os.access(debian, os.X_OK) else None)
    if found:
        return found
    unavailable("HAProxy", "haproxy is not installed (apt-get install haproxy)")


def balancer_env(
    bind: str, api_a: str, api_b: str, admin: str, stream_a: str, stream_b: str
) -> dict[str, str]:
    """The environment the config reads its addresses from (host:port each)."""
    return {
        **os.environ,
        "LB_BIND": bind,
        "LB_API_A": api_a,
        "LB_API_B": api_b,
        "LB_ADMIN": admin,
        "LB_STREAM_A": stream_a,
        "LB_STREAM_B": stream_b,
    }


class Balancer(LoggedProcess):
    """`haproxy -db -f deploy/haproxy.cfg` in the foreground, its log in a file."""

    def __init__(
        self, workdir: Path, replica_urls: list[str], stream_urls: list[str] | None = None
    ) -> None:
        """`stream_urls`: where the replicas' streams go (default: their API ports)."""
        hostports = [url.removeprefix("http://") for url in replica_urls]
        streams = [url.removeprefix("http://") for url in stream_urls or replica_urls]
        port, self.admin_port = free_ports(2)
        self.url = f"http://127.0.0.1:{port}"
        env = balancer_env(
            f"127.0.0.1:{port}", *hostports, f"127.0.0.1:{self.admin_port}", *streams
        )
        command = [haproxy_executable(), "-db", "-f", str(HAPROXY_CONFIG)]
        super().__init__(command, env, workdir / "haproxy.log")

    def wait_ready(self, timeout: float = 15.0) -> None:
        """Until both replicas are up in the balancer and a request passes through it."""

        def ready() -> bool:
            self.check_running("haproxy")
            try:
                passes = httpx.get(self.url + "/readyz", timeout=1).status_code == 200
            except httpx.HTTPError:
                return False
            return passes and all(self.server_up(name) for name in SERVERS)

        wait_until(ready, timeout, "haproxy to route to both replicas", step=0.1)

    def runtime(self, command: str) -> str:
        """One command of the runtime API (the config's `stats socket`)."""
        with socket.create_connection(("127.0.0.1", self.admin_port), timeout=5) as s:
            s.sendall(command.encode() + b"\n")
            chunks = []
            while chunk := s.recv(65536):
                chunks.append(chunk)
        return b"".join(chunks).decode()

    def server_up(self, name: str) -> bool:
        """Whether the health checks hold server `name` up (operational state 2)."""
        for line in self.runtime("show servers state api").splitlines():
            fields = line.split()
            if len(fields) > 5 and fields[3] == name:
                return fields[5] == "2"
        raise AssertionError(f"no server {name!r} in haproxy's state")
