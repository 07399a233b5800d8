"""The `drift` command: serve, migrate, worker, keys, simulate (+ evaluate, stream)."""

from __future__ import annotations

import argparse
import contextlib
import gc
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from service.platform.settings import Settings, get_settings

if TYPE_CHECKING:
    from fastapi import FastAPI

logger = logging.getLogger("service.cli")

#: uvicorn options of `drift serve` (bench/echo_server.py runs its ceiling with the same).
#: websockets' Sans-I/O protocol: the cheapest message of the WebSocket implementations and
#: servers compared by bench/bench_servers.py (uvicorn's "auto" picks it too, when
#: websockets is installed). permessage-deflate off: compressing float64 frames (noise,
#: barely compressible) cost half the stream throughput (bench/bench_load.py).
UVICORN_OPTIONS: dict = {"ws": "websockets-sansio", "ws_per_message_deflate": False}


#: The one line a quiet `drift serve` (or `drift worker`) logs: where it serves.
announce = logging.getLogger("service.cli.announce")


def setup_logging(level: str | None) -> None:
    """One line per record on stderr: time, level, logger, message.

    level None (no DRIFT_LOG_LEVEL, no -v) is quiet: warnings and errors, and the
    `announce` line; a level shows everything at it (the libraries' lines included)."""
    logging.basicConfig(
        level=(level or "WARNING").upper(),
        format="%(asctime)s %(levelname)s %(name)s %(message)s",
        stream=sys.stderr,
        force=True,
    )
    if level is None:
        announce.setLevel(logging.INFO)


def _url_for_log(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def cmd_migrate(args: argparse.Namespace) -> int:
    """Apply the Alembic migrations up to head."""
    settings: Settings = args.settings
    from service.platform.db import upgrade

    logger.info("migrating %s", _url_for_log(settings.database_url))
    upgrade(settings.database_url)
    logger.info("database at head")
    return 0


#: gc.set_threshold for `drift serve`: a young collection every 10,000 net allocations
#: instead of 700. Each one promotes whatever is alive at that moment (frames in flight),
#: and promotions are what trigger full collections: in a 10 s load of 1,000 streams, the
#: defaults gave two full collections (0.6-1.0 s together, every stream stopped), these
#: none (bench/loadgen reports them per run; docs/design-choices.md, "Garbage collection").
GC_THRESHOLDS = (10_000, 20, 20)


def tune_gc() -> int:
    """Garbage collection for a long-running stream server; returns the objects frozen.

    Imports the app, then moves every object so far out of the collector's reach
    (gc.freeze): modules, classes and functions live as long as the process anyway, and
    a full collection then visits only what the service created since (streams,
    requests, models). Then sets GC_THRESHOLDS."""
    import service.app  # noqa: F401 - its imports: numpy, scikit-learn, SQLAlchemy, FastAPI

    gc.collect()
    gc.freeze()
    gc.set_threshold(*GC_THRESHOLDS)
    frozen = gc.get_freeze_count()
    logger.info("gc: %d startup objects frozen, thresholds %s", frozen, GC_THRESHOLDS)
    return frozen


def serve_app() -> FastAPI:
    """The app of one `drift serve` process (the uvicorn factory): logging and the GC
    tuned in this process first, since with several processes each is a fresh
    interpreter (uvicorn spawns them)."""
    settings = get_settings()
    setup_logging(settings.log_level)
    tune_gc()
    from service.app import create_app

    return create_app(settings)


def cmd_serve(args: argparse.Namespace) -> int:
    """Apply migrations, then serve the API with uvicorn in `processes` processes, and the
    stream's data plane beside it in each when a stream port is given."""
    settings: Settings = args.settings
    import uvicorn

    from service.platform.httpserver import HTTP_PROTOCOL

    cmd_migrate(args)
    host = args.host or settings.host
    port = args.port or settings.port
    processes = args.processes if args.processes is not None else settings.processes
    stream_port = args.stream_port if args.stream_port is not None else settings.stream_port
    # every process builds its app from the environment (serve_app): the options go there
    os.environ["DRIFT_HOST"] = host
    os.environ["DRIFT_PROCESSES"] = str(processes)
    if stream_port is not None:
        os.environ["DRIFT_STREAM_PORT"] = str(stream_port)
    get_settings.cache_clear()
    announce.info(
        "serving on http://%s:%s (dashboard /dashboard, API docs /docs)%s with %d process%s%s",
        host,
        port,
        "" if stream_port is None else f", streams also on ws://{host}:{stream_port}",
        processes,
        "" if processes == 1 else "es",
        "" if settings.log_level else "; -v or DRIFT_LOG_LEVEL=INFO for the request log",
    )
    uvicorn.run(
        "service.cli.main:serve_app",
        factory=True,
        host=host,
        port=port,
        workers=processes if processes > 1 else None,
        log_level=(settings.log_level or "warning").lower(),
        access_log=False,  # service.access logs one line per request
        log_config=None,
        http=HTTP_PROTOCOL,  # a bound on a request head's arrival (settings.header_timeout_s)
        **UVICORN_OPTIONS,
    )
    return 0


def cmd_worker(args: argparse.Namespace) -> int:
    """Run a training worker until SIGTERM/SIGINT."""
    settings: Settings = args.settings
    from service.training.jobs import run_worker

    stop = threading.Event()

    def _stop(signum, _frame) -> None:
        logger.info("signal %s: stopping after the current job", signum)
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    announce.info("worker started on %s", _url_for_log(settings.database_url))
    run_worker(settings, stop)
    logger.info("worker stopped")
    return 0


@contextlib.contextmanager
def _keys_session(settings: Settings):
    """A session on the migrated database, its engine disposed after."""
    from service.platform.db import make_engine, make_session_factory, session_scope, upgrade

    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    try:
        with session_scope(make_session_factory(engine)) as session:
            yield session
    finally:
        engine.dispose()


def cmd_keys_create(args: argparse.Namespace) -> int:
    """Create a key and print its token (the only time it is shown)."""
    settings: Settings = args.settings
    from service.queries.keys import create_key

    scopes = [s.strip() for s in args.scopes.split(",") if s.strip()]
    try:
        with _keys_session(settings) as session:
            key, token = create_key(session, args.name, scopes, args.serial)
            key_id = key.id
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(token)
    print(f"created key {key_id} ({args.name}); the token is shown only once", file=sys.stderr)
    return 0


def cmd_keys_list(args: argparse.Namespace) -> int:
    """Print every key (never tokens): id, name, prefix, scopes, serial pattern, state."""
    settings: Settings = args.settings
    from service.queries.keys import list_keys

    with _keys_session(settings) as session:
        rows = [
            (
                str(k.id),
                k.name,
                k.prefix + "…",
                ",".join(k.scopes),
                k.serial_pattern or "*",
                "revoked" if k.revoked_at else "active",
                k.created_at.strftime("%Y-%m-%dT%H:%M:%SZ"),
            )
            for k in list_keys(session)
        ]
    header = ("ID", "NAME", "PREFIX", "SCOPES", "SERIALS", "STATE", "CREATED")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    for row in [header, *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
    return 0


def cmd_keys_revoke(args: argparse.Namespace) -> int:
    """Revoke a key by id."""
    settings: Settings = args.settings
    from service.queries.keys import revoke_key

    with _keys_session(settings) as session:
        key = revoke_key(session, args.id)
    if key is None:
        print(f"error: no key {args.id}", file=sys.stderr)
        return 1
    print(f"revoked key {args.id}", file=sys.stderr)
    return 0


def write_run_csv(path: Path, run) -> None:
    """A run as the API's CSV body (`t_s,<axes>[,temp_c]`, mg): POST it as it is, with
    `Content-Type: text/csv`, or replay it with `drift stream --csv`."""
    import numpy as np

    columns = [np.asarray(run.t_s), *(np.asarray(v) for v in run.axes.values())]
    header = ["t_s", *run.axes]
    if run.temperature_c is not None:
        columns.append(np.asarray(run.temperature_c))
        header.append("temp_c")
    table = np.column_stack(columns)
    np.savetxt(path, table, fmt="%.10g", delimiter=",", header=",".join(header), comments="")


def cmd_simulate_csv(args: argparse.Namespace, axes: tuple[str, ...]) -> int:
    """Write simulated runs as CSV files, one folder per device (no server needed)."""
    from models.simulate import simulate_runs

    out = Path(args.csv)
    for d in range(args.devices):
        serial = f"{args.serial_prefix}{d + 1:04d}"
        folder = out / serial
        folder.mkdir(parents=True, exist_ok=True)
        runs = simulate_runs(args.runs, seed=args.seed + d, n_samples=args.samples, axes=axes)
        for i, run in enumerate(runs):
            write_run_csv(folder / f"run-{i + 1:02d}.csv", run)
        print(f"wrote {len(runs)} runs of {serial} to {folder}", file=sys.stderr)
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    """Upload simulated runs of N devices to a server over HTTP (optionally train them),
    or with --csv write them as files."""
    axes = tuple(a for a in args.axes.split(",") if a)
    if args.csv:
        return cmd_simulate_csv(args, axes)
    import httpx
    from tqdm import tqdm

    from models.simulate import simulate_runs

    headers = {"Authorization": f"Bearer {args.token}"} if args.token else {}
    total = args.devices * args.runs
    failures = []
    start = time.monotonic()
    with (
        httpx.Client(base_url=args.url.rstrip("/"), headers=headers, timeout=60) as http,
        tqdm(total=total, unit="run", desc="uploading", disable=args.quiet) as bar,
    ):
        for d in range(args.devices):
            serial = f"{args.serial_prefix}{d + 1:04d}"
            runs = simulate_runs(args.runs, seed=args.seed + d, n_samples=args.samples, axes=axes)
            for run in runs:
                body = {
                    "t_s": run.t_s.tolist(),
                    "unit": "mg",
                    "axes": {a: v.tolist() for a, v in run.axes.items()},
                    "reference": dict(run.reference_mg),
                    "label": f"simulated {run.run_id}",
                }
                if run.temperature_c is not None:
                    body["temperature_c"] = run.temperature_c.tolist()
                r = http.post(f"/v1/devices/{serial}/runs", json=body)
                if r.status_code not in (200, 201):
                    failures.append(f"{serial}: HTTP {r.status_code} {r.text[:200]}")
                bar.update()
            if args.train:
                r = http.post(f"/v1/devices/{serial}/models", json={})
                if r.status_code in (201, 202):
                    logger.info("%s: training job %s", serial, r.json().get("job", {}).get("id"))
                else:
                    failures.append(f"{serial}: training HTTP {r.status_code} {r.text[:200]}")
    for failure in failures:
        print(failure, file=sys.stderr)
    elapsed = time.monotonic() - start
    print(f"uploaded {total - len(failures)}/{total} runs in {elapsed:.1f} s", file=sys.stderr)
    return 1 if failures else 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


#: Commands that are the service: quiet but for the line saying where they serve, unless
#: DRIFT_LOG_LEVEL or -v asks for more. The others are tools for a person: warnings only.
SERVICE_COMMANDS = ("serve", "worker", "migrate")


class _Subcommands(argparse._SubParsersAction):
    """Every subcommand takes -v/--verbose (logs) and -q/--quiet (no progress bar)."""

    def add_parser(self, name, **kwargs):
        parser = super().add_parser(name, **kwargs)
        parser.add_argument(
            "-v", "--verbose", action="store_true", help="log what the command does (stderr)"
        )
        parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
        return parser


def build_parser() -> argparse.ArgumentParser:
    """The `drift` argument parser (also used by tests to check Docker commands)."""
    parser = argparse.ArgumentParser(prog="drift", description="MEMS zero-drift service")
    parser.register("action", "parsers", _Subcommands)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("serve", help="apply migrations and serve the API")
    p.add_argument("--host", default=None, help="bind address (default DRIFT_HOST or 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (default DRIFT_PORT or 8000)")
    p.add_argument(
        "--processes",
        type=_positive_int,
        default=None,
        help="API server processes on the port (default DRIFT_PROCESSES or 1)",
    )
    p.add_argument(
        "--stream-port",
        type=int,
        default=None,
        help="the stream's data plane port, in every process (default DRIFT_STREAM_PORT; "
        "none: streams on the API port only)",
    )
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("migrate", help="apply the database migrations")
    p.set_defaults(func=cmd_migrate)

    p = sub.add_parser("worker", help="run a training worker")
    p.set_defaults(func=cmd_worker)

    keys_parser = sub.add_parser("keys", help="manage API keys")
    keys_parser.register("action", "parsers", _Subcommands)
    keys = keys_parser.add_subparsers(dest="keys_command", required=True)
    p = keys.add_parser("create", help="create a key and print its token once")
    p.add_argument("--name", required=True)
    p.add_argument("--scopes", required=True, help="comma separated, e.g. runs:write,read")
    p.add_argument("--serial", default=None, help="serial pattern (glob), e.g. 'LINE3-*'")
    p.set_defaults(func=cmd_keys_create)
    p = keys.add_parser("list", help="list keys (never their tokens)")
    p.set_defaults(func=cmd_keys_list)
    p = keys.add_parser("revoke", help="revoke a key")
    p.add_argument("id", type=int)
    p.set_defaults(func=cmd_keys_revoke)

    p = sub.add_parser("simulate", help="upload simulated devices' runs to a server")
    p.add_argument("--url", default="http://127.0.0.1:8000", help="the server's base URL")
    p.add_argument("--token", default=None, help="an API key with runs:write (and models:write)")
    p.add_argument("--devices", type=int, default=3, help="number of simulated devices")
    p.add_argument("--runs", type=int, default=9, help="runs per device")
    p.add_argument("--samples", type=int, default=1024, help="samples per run")
    p.add_argument("--axes", default="x", help="comma separated axes, e.g. x,y")
    p.add_argument("--serial-prefix", default="SIM-", help="serials are PREFIX0001, PREFIX0002, …")
    p.add_argument("--seed", type=int, default=0, help="seed of the first device")
    p.add_argument("--train", action="store_true", help="request training after the upload")
    p.add_argument(
        "--csv",
        metavar="DIR",
        default=None,
        help="write the runs as CSV files under DIR/<serial>/ instead of uploading them",
    )
    p.set_defaults(func=cmd_simulate)

    from service.cli import evaluate, stream

    evaluate.register(sub)
    stream.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `drift`."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "verbose", False) and not os.environ.get("DRIFT_LOG_LEVEL"):
        # -v: INFO, in this process and in the server processes uvicorn spawns
        os.environ["DRIFT_LOG_LEVEL"] = "INFO"
        get_settings.cache_clear()
    settings = get_settings()
    if args.command in SERVICE_COMMANDS:
        setup_logging(settings.log_level)
    else:  # a person's tool: warnings only (no migration or HTTP chatter) unless asked
        setup_logging(settings.log_level or "WARNING")
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    args.settings = settings
    return int(func(args) or 0)
