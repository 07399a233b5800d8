"""Service configuration: one `Settings` class, read from `DRIFT_*` environment variables."""

from __future__ import annotations

from functools import lru_cache

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

MiB = 1024 * 1024


class Settings(BaseSettings):
    """Every knob and limit of the service (env prefix `DRIFT_`, e.g. `DRIFT_DATABASE_URL`)."""

    model_config = SettingsConfigDict(env_prefix="DRIFT_", extra="ignore")

    database_url: str = "sqlite:///./drift.db"
    admin_token: SecretStr | None = None
    host: str = "127.0.0.1"
    port: int = 8000
    #: The data plane's port (service.dataplane): the stream alone, on its own lean server,
    #: in the API's process and event loop. None: no data plane (the API port still answers
    #: streams); 0: a free port of the system's choosing (tests).
    stream_port: int | None = Field(default=None, ge=0, le=65535)
    #: API server processes of `drift serve` (uvicorn workers on one port). Each has its
    #: own event loop, model cache, stream and rate limits and metrics.
    processes: int = Field(default=1, ge=1)
    max_body_bytes: int = 64 * MiB
    max_samples_per_run: int = 20_000_000
    #: Samples per axis of one `/compensate` body: its arrays, the answer's and the
    #: answer's JSON are all in memory at once (bench/bench_compensate.py measures what a
    #: million cost), so this bounds one request's memory; a longer recording is sent in
    #: parts, or streamed.
    max_compensate_samples: int = Field(default=2_000_000, ge=1)
    #: Uploads whose bodies are read and parsed at once, per process; more wait (their
    #: sockets unread), so that memory is bounded by this many runs' arrays.
    max_concurrent_uploads: int = Field(default=16, ge=1)
    #: Of those, how many one key may hold at once (None: a quarter, at least 1), so that a
    #: key whose uploads stall (or a script gone wrong) leaves the other keys slots of their
    #: own; its further uploads wait for its own slots. More than the cores gains a key
    #: little anyway: validating and storing take one core each (`UploadLimits.storing`).
    max_concurrent_uploads_per_key: int | None = Field(default=None, ge=1)
    #: How long a request body may take to arrive, after the model of Apache's
    #: mod_reqtimeout: no bytes for `body_idle_timeout_s`, or more than `body_timeout_s`
    #: plus one second per `body_min_rate_bytes_s` bytes received since the handler began
    #: reading it, and the request gets 408 (its upload slot freed). The grace covers a
    #: client's start and the server's own pauses (a parse batch); the rate is about a
    #: 128 kbit/s link's, slower than any wired line or buffering proxy, so only a stalled
    #: or trickling client meets it. These are choices, not measurements: a deployment
    #: with slower links raises them.
    body_idle_timeout_s: float = Field(default=10.0, gt=0)
    body_timeout_s: float = Field(default=20.0, gt=0)
    body_min_rate_bytes_s: float = Field(default=16 * 1024, gt=0)
    #: Seconds a connection may take to send a complete request head (request line and
    #: headers; on the data plane, its WebSocket upgrade) once it is open or its previous
    #: response was sent; past it the server closes it. uvicorn itself bounds only a silent
    #: connection after a response (its 5 s keep-alive), not one that never completes a
    #: request (service.platform.httpserver).
    header_timeout_s: float = Field(default=10.0, gt=0)
    max_ws_frame_bytes: int = 1 * MiB
    max_streams_per_key: int = 256
    max_streams: int = 2000
    model_cache_size: int = 64
    activation_poll_s: float = 0.5
    #: PostgreSQL: LISTEN for activations and revocations (pushed by the database). Off:
    #: poll only, e.g. behind a transaction-pooling PgBouncer, which cannot carry LISTEN.
    activation_listen: bool = True
    #: Seconds between activation polls while the listener is connected (a fallback for
    #: changes made outside the service); activation_poll_s applies while it is not.
    activation_poll_listening_s: float = Field(default=30.0, gt=0)
    job_lease_s: float = 60.0
    worker_poll_s: float = 0.2
    in_process_worker: bool | None = None
    wait_timeout_s: float = 60.0
    #: None: quiet (warnings, and the line saying where `drift serve` listens); a level
    #: such as INFO logs everything at it (requests, migrations, training jobs).
    log_level: str | None = None
    #: Origins allowed by CORS; empty (the default) means no CORS headers at all (closed).
    cors_origins: list[str] = []
    #: Requests per minute per API key (token bucket, per process); 0 turns the limit off.
    rate_limit_per_min: float = 0.0
    #: Bucket size of the per-key limit (requests allowed at once); 0 means rate_limit_per_min.
    rate_limit_burst: int = 0
    #: `Retry-After` seconds of the 503 answered while the database is unreachable.
    db_retry_after_s: int = 2
    #: Seconds to wait for a new PostgreSQL connection (and for a pooled one) before 503.
    db_connect_timeout_s: float = 5.0
    #: Fault-injection tests only: every fit sleeps this long first (0 in production).
    training_delay_s: float = 0.0

    @property
    def upload_slots_per_key(self) -> int:
        """`max_concurrent_uploads_per_key` resolved: None means a quarter of the slots."""
        if self.max_concurrent_uploads_per_key is None:
            return max(1, self.max_concurrent_uploads // 4)
        return min(self.max_concurrent_uploads_per_key, self.max_concurrent_uploads)

    @property
    def use_in_process_worker(self) -> bool:
        """`in_process_worker` resolved: None means True for SQLite (one process holds the
        embedded database), False otherwise (separate `drift worker`s share the queue)."""
        if self.in_process_worker is None:
            return self.database_url.startswith("sqlite")
        return self.in_process_worker


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process's settings from the environment (cached; tests build `Settings` directly)."""
    return Settings()
