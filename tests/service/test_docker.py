"""Docker files, checked without a Docker engine: YAML, commands, env vars, ports, COPY."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
from pathlib import Path

import pytest
import yaml

from service.cli.main import build_parser
from service.platform.settings import Settings
from tests.balancer import HAPROXY_CONFIG, haproxy_executable

ROOT = Path(__file__).parents[2]


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


@pytest.fixture(scope="module")
def dockerfile() -> str:
    return (ROOT / "Dockerfile").read_text()


def _instructions(dockerfile: str) -> list[tuple[str, str]]:
    text = re.sub(r"\\\n", " ", dockerfile)
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def _parse_drift(argv: list[str]):
    assert argv[0] == "drift", argv
    return build_parser().parse_args(argv[1:])  # SystemExit on an unknown subcommand/option


def test_compose_services(compose):
    services = compose["services"]
    assert {"db", "migrate", "api-a", "api-b", "worker"} <= set(services)
    assert services["db"]["image"].startswith("postgres:16")
    assert "healthcheck" in services["db"]
    assert services["migrate"]["depends_on"]["db"]["condition"] == "service_healthy"
    for name in ("api-a", "api-b", "worker"):
        assert services[name]["depends_on"]["migrate"]["condition"] == (
            "service_completed_successfully"
        )


def test_compose_commands_are_drift_subcommands(compose):
    commands = {}
    for name, service in compose["services"].items():
        if "command" in service and name != "db":
            argv = service["command"]
            argv = shlex.split(argv) if isinstance(argv, str) else argv
            commands[name] = _parse_drift(argv).command
    assert commands == {
        "migrate": "migrate",
        "api-a": "serve",
        "api-b": "serve",
        "worker": "worker",
    }


def test_compose_env_vars_are_settings(compose):
    fields = {f"DRIFT_{n.upper()}" for n in Settings.model_fields}
    for name, service in compose["services"].items():
        for var in service.get("environment") or {}:
            if var.startswith("DRIFT_"):
                assert var in fields, (name, var)
        if name not in ("db", "balancer"):
            url = service["environment"]["DRIFT_DATABASE_URL"]
            assert url.startswith("postgresql+psycopg://")


def test_compose_ports(compose, dockerfile):
    exposed = {
        int(port)
        for word, rest in _instructions(dockerfile)
        if word == "EXPOSE"
        for port in rest.split()
    }
    stream_port = int(re.search(r"\bDRIFT_STREAM_PORT=(\d+)", dockerfile).group(1))
    assert exposed == {Settings().port, stream_port}
    host_ports = []
    for name in ("api-a", "api-b"):
        service = compose["services"][name]
        args = _parse_drift(service["command"])
        containers = []
        for mapping in service["ports"]:
            host, container = (int(p) for p in mapping.split(":"))
            assert container in exposed
            host_ports.append(host)
            containers.append(container)
        # the API port and the data plane's, as the image exposes them
        assert containers == [args.port or Settings().port, args.stream_port or stream_port]
    assert len(set(host_ports)) == 4


def test_compose_balancer_uses_the_project_config(compose):
    balancer = compose["services"]["balancer"]
    assert balancer["image"].startswith("haproxy:2.6")
    (mount,) = balancer["volumes"]
    source, target, *_ = mount.split(":")
    assert (ROOT / source).resolve() == HAPROXY_CONFIG.resolve()
    assert target == "/usr/local/etc/haproxy/haproxy.cfg"  # where the image's CMD reads it
    env = balancer["environment"]
    config = HAPROXY_CONFIG.read_text()
    defaults = dict(re.findall(r"\$\{(\w+)-([^}]*)\}", config))  # ${VAR-default}
    assert set(re.findall(r"\$\{(\w+)", config)) == set(defaults)  # each has a default
    assert set(env) <= set(defaults), set(env) - set(defaults)  # compose sets what is read
    assert {var: defaults[var] for var in env} == env  # the file alone matches compose
    replicas = []
    for var, stream in (("LB_API_A", "LB_STREAM_A"), ("LB_API_B", "LB_STREAM_B")):
        # each names an API replica and its container port, and the same replica's data plane
        host, port = env[var].rsplit(":", 1)
        args = _parse_drift(compose["services"][host]["command"])
        assert args.command == "serve" and args.port == int(port)
        assert env[stream] == f"{host}:{args.stream_port}"
        replicas.append(host)
    assert set(balancer["depends_on"]) == set(replicas) == {"api-a", "api-b"}
    (mapping,) = balancer["ports"]
    assert mapping.split(":")[1] == env["LB_BIND"].rsplit(":", 1)[1]


def test_haproxy_config_check(compose):
    """`haproxy -c` on the project's config, with compose's variables (replicas as
    loopback addresses: compose's names do not resolve here)."""
    env = {
        **compose["services"]["balancer"]["environment"],
        "LB_API_A": "127.0.0.1:8001",
        "LB_API_B": "127.0.0.1:8002",
        "LB_STREAM_A": "127.0.0.1:8011",
        "LB_STREAM_B": "127.0.0.1:8012",
    }
    check = subprocess.run(
        [haproxy_executable(), "-c", "-f", str(HAPROXY_CONFIG)],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        timeout=30,
    )
    out = check.stdout + check.stderr
    assert check.returncode == 0, out
    assert "Configuration file is valid" in out and "WARNING" not in out, out


def test_dockerfile(dockerfile):
    ins = _instructions(dockerfile)
    words = [w for w, _ in ins]
    assert ins[0] == ("FROM", "python:3.11-slim")
    user = [rest for w, rest in ins if w == "USER"]
    assert user and user[-1] not in ("root", "0")
    assert words.index("USER") < words.index("CMD")
    health = next(rest for w, rest in ins if w == "HEALTHCHECK")
    assert "urllib" in health and "/healthz" in health and "curl" not in health
    assert any(w == "RUN" and "pip install ." in rest for w, rest in ins)
    cmd = next(rest for w, rest in ins if w == "CMD")
    argv = __import__("json").loads(cmd)
    args = _parse_drift(argv)
    assert args.command == "serve" and args.host == "0.0.0.0"
    for var in re.findall(r"\b(DRIFT_[A-Z_]+)=", dockerfile):
        assert var[len("DRIFT_") :].lower() in Settings.model_fields, var


def test_copied_files_exist(dockerfile):
    ignored = (ROOT / ".dockerignore").read_text().split()
    for word, rest in _instructions(dockerfile):
        if word == "COPY":
            *sources, _dest = rest.split()
            for src in sources:
                assert (ROOT / src).exists(), src
                assert src not in ignored, src
