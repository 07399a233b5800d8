"""Per-process model cache and activation notices.

`ModelCache` keeps loaded `DriftModel`s in an LRU keyed by (serial, version), bounded by
settings.model_cache_size; a miss loads the artifact from the database in a short session
(in a thread when called from async code) and verifies its sha256 before
`DriftModel.from_bytes`. It also tracks the active version of the serials that open streams
"watch", and whether the keys behind them were revoked. Changes arrive three ways:

- an activation through this process is noted at once (`note_activation`);
- on PostgreSQL, `service.serving.listener` notes the notices every committed activation and
  revocation sends (`note_activation`, `note_revocation`), within milliseconds;
- a poller task reads `devices.active_version` of the watched serials and the revocation
  of the watched keys: every settings.activation_poll_s while no listener is connected
  (SQLite, or PostgreSQL during an outage), every settings.activation_poll_listening_s
  while one is (a fallback for changes made outside the service), and at once when the
  listener connects or drops (notices sent while it was away are lost).

Streams compare `active_version(serial)` with their model at each frame (a dict lookup,
no I/O).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass

import anyio

from models.drift import DriftModel
from service.platform.db import SessionFactory, session_scope
from service.queries import keys as key_queries
from service.queries import versions as queries

log = logging.getLogger(__name__)

#: Notices remembered per serial (and revoked keys) for streams that start just after one.
NOTED_MAX = 4096
#: Seconds after a notice during which a stream that starts watching its serial triggers a
#: refresh: longer than a stream's start takes (its read of the active version, a model
#: load), so a notice it could not see is never left to the fallback poll.
NOTICE_RACE_S = 10.0


class ArtifactError(RuntimeError):
    """A stored artifact does not match its sha256 or cannot be loaded."""


@dataclass(frozen=True)
class LoadedModel:
    """A model version ready to compensate with."""

    serial: str
    version: int
    model: DriftModel
    artifact_sha256: str

    @property
    def axes(self) -> list[str]:
        return list(self.model.axes_)

    @property
    def uses_temperature(self) -> bool:
        return bool(self.model.has_temperature_)


class ModelCache:
    """LRU of loaded models plus the active version of watched serials."""

    def __init__(
        self,
        factory: SessionFactory,
        size: int = 64,
        poll_s: float = 0.5,
        listening_poll_s: float = 30.0,
    ) -> None:
        self.factory = factory
        self.size = max(1, int(size))
        self.poll_s = poll_s
        self.listening_poll_s = listening_poll_s
        self.listening = False  # a listener is connected: notices arrive, poll seldom
        self.refreshes = 0  # refresh_active calls that queried (for tests and benchmarks)
        self._models: OrderedDict[tuple[str, int], LoadedModel] = OrderedDict()
        self._lock = threading.Lock()
        self._load_locks: dict[tuple[str, int], threading.Lock] = {}
        self._active: dict[str, int | None] = {}
        self._watchers: Counter[str] = Counter()
        self._keys: Counter[int] = Counter()  # API key ids behind open streams
        self._revoked: set[int] = set()  # ... of which these were revoked
        # serial -> (epoch, monotonic time) of its last noted activation, watched or not:
        # a refresh keeps what was noted after it began, and a stream that starts watching
        # just after a notice it could not see yet gets a refresh (see `watch`).
        self._noted: OrderedDict[str, tuple[int, float]] = OrderedDict()
        self._epoch = 0
        self._revoked_seen: OrderedDict[int, None] = OrderedDict()  # ... keys, likewise
        self._task: asyncio.Task | None = None
        self._wake: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.loads = 0  # artifacts loaded from the database (for tests and logs)

    # ----------------------------------------------------------------- models

    def get_sync(self, serial: str, version: int) -> LoadedModel | None:
        """The loaded model of (serial, version), or None if no such version (blocking)."""
        key = (serial, version)
        with self._lock:
            hit = self._models.get(key)
            if hit is not None:
                self._models.move_to_end(key)
                return hit
            load_lock = self._load_locks.setdefault(key, threading.Lock())
        with load_lock:  # one load per key even when many streams start at once
            with self._lock:
                hit = self._models.get(key)
            if hit is not None:
                return hit
            loaded = self._load(serial, version)
            with self._lock:
                self._load_locks.pop(key, None)
                if loaded is None:
                    return None
                self._models[key] = loaded
                self._models.move_to_end(key)
                while len(self._models) > self.size:
                    self._models.popitem(last=False)
            return loaded

    async def get(self, serial: str, version: int) -> LoadedModel | None:
        """`get_sync` without blocking the event loop on a miss."""
        with self._lock:
            hit = self._models.get((serial, version))
            if hit is not None:
                self._models.move_to_end((serial, version))
                return hit
        return await anyio.to_thread.run_sync(self.get_sync, serial, version)

    def _load(self, serial: str, version: int) -> LoadedModel | None:
        with session_scope(self.factory) as session:
            found = queries.artifact_of(session, serial, version)
        if found is None:
            return None
        artifact, sha256 = found
        if hashlib.sha256(artifact).hexdigest() != sha256:
            raise ArtifactError(f"artifact of {serial} v{version} does not match its sha256")
        try:
            # prepare(): build the fast predictors here, in the loading thread, not on the
            # first frame of a stream.
            model = DriftModel.from_bytes(artifact).prepare()
        except ValueError as exc:
            raise ArtifactError(f"artifact of {serial} v{version} cannot be loaded: {exc}") from exc
        self.loads += 1
        log.info("model loaded: serial=%s model_version=%d", serial, version)
        return LoadedModel(serial, version, model, sha256)

    def __len__(self) -> int:
        return len(self._models)

    # ------------------------------------------------------ active versions

    def watch(self, serial: str, active: int | None) -> None:
        """Follow `serial`'s active version (a stream opened); `active` as read at its start."""
        with self._lock:
            self._watchers[serial] += 1
            first = serial not in self._active
            self._active.setdefault(serial, active)
            noted = self._noted.get(serial)
        # A notice that arrived between the stream's read and now was dropped (the serial
        # was not watched) and may be newer than `active`, or older: only the database
        # knows, so ask it once rather than wait for the fallback poll.
        if first and noted is not None and noted[1] >= _now() - NOTICE_RACE_S:
            self.request_refresh()

    def unwatch(self, serial: str) -> None:
        """A stream of `serial` closed."""
        with self._lock:
            self._watchers[serial] -= 1
            if self._watchers[serial] <= 0:
                del self._watchers[serial]
                self._active.pop(serial, None)

    def watch_key(self, key_id: int) -> None:
        """A stream opened with key `key_id`: notices and the poller say if it gets revoked."""
        with self._lock:
            self._keys[key_id] += 1
            if key_id in self._revoked_seen:  # revoked after the stream authenticated
                self._revoked.add(key_id)

    def unwatch_key(self, key_id: int) -> None:
        with self._lock:
            self._keys[key_id] -= 1
            if self._keys[key_id] <= 0:
                del self._keys[key_id]
                self._revoked.discard(key_id)

    def is_revoked(self, key_id: int | None) -> bool:
        """True once key `key_id` was seen revoked (no I/O)."""
        return key_id in self._revoked

    def watched(self) -> list[str]:
        with self._lock:
            return list(self._watchers)

    def active_version(self, serial: str) -> int | None:
        """The last known active version of a watched serial (no I/O)."""
        return self._active.get(serial)

    def note_activation(self, serial: str, version: int) -> None:
        """A committed activation (through this process, or a notice from the database):
        streams see it at their next frame."""
        with self._lock:
            self._epoch += 1
            self._noted[serial] = (self._epoch, _now())
            self._noted.move_to_end(serial)
            while len(self._noted) > NOTED_MAX:
                self._noted.popitem(last=False)
            changed = serial in self._watchers and self._active.get(serial) != version
            if changed:
                self._active[serial] = version
        if changed:
            log.info("activation noted: serial=%s model_version=%d", serial, version)

    def note_revocation(self, key_id: int) -> None:
        """A committed key revocation: the streams opened with it end at their next frame."""
        with self._lock:
            self._revoked_seen[key_id] = None
            while len(self._revoked_seen) > NOTED_MAX:
                self._revoked_seen.popitem(last=False)
            closing = key_id in self._keys and key_id not in self._revoked
            if closing:
                self._revoked.add(key_id)
        if closing:
            log.info("key revoked, its streams close: key_id=%d", key_id)

    def refresh_active(self) -> None:
        """Read `devices.active_version` of the watched serials and the revocation of the
        watched keys (blocking)."""
        serials = self.watched()
        with self._lock:
            keys = [k for k in self._keys if k not in self._revoked]
            began = self._epoch
        if not serials and not keys:
            return
        with session_scope(self.factory) as session:
            found = queries.active_versions(session, serials) if serials else {}
            revoked = key_queries.revoked_keys(session, keys) if keys else set()
        self.refreshes += 1
        if revoked:
            with self._lock:
                self._revoked |= {k for k in revoked if k in self._keys}
            log.info("keys revoked, their streams close: key_ids=%s", sorted(revoked))
        with self._lock:
            for serial, active in found.items():
                noted = self._noted.get(serial)
                if noted is not None and noted[0] > began:
                    continue  # noted while this read was in flight: the note is as new
                if serial in self._watchers and self._active.get(serial) != active:
                    log.info("active version changed: serial=%s model_version=%s", serial, active)
                    self._active[serial] = active

    # ---------------------------------------------------------------- poller

    def set_listening(self, listening: bool) -> None:
        """The listener connected (True) or dropped (False): the poller refreshes at once
        (what changed while no notice could arrive) and then polls at the matching pace."""
        self.listening = listening
        self.request_refresh()

    def request_refresh(self) -> None:
        """Have the poller refresh now (from any thread; nothing before `start`)."""
        loop, wake = self._loop, self._wake
        if loop is None or wake is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # the loop closed meanwhile (shutdown)
            loop.call_soon_threadsafe(wake.set)

    def poll_interval(self) -> float:
        """Seconds between two polls in the current mode."""
        return self.listening_poll_s if self.listening else self.poll_s

    async def _poll(self) -> None:
        wake = self._wake
        while True:
            # (asyncio.timeout, not wait_for: on Python 3.11 wait_for loses a cancellation
            # that comes with a wake-up, and stop() would wait forever.)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.poll_interval()):
                    await wake.wait()
            wake.clear()  # a request made during the refresh below wakes the next round
            try:
                await anyio.to_thread.run_sync(self.refresh_active)
            except Exception as exc:  # the poller outlives database outages
                from service.platform.errors import is_outage

                if is_outage(exc):
                    log.warning(
                        "activation poll failed (database unavailable; streams keep their "
                        "cached models): %s",
                        str(exc).splitlines()[0] if str(exc) else type(exc).__name__,
                    )
                else:
                    log.exception("activation poll failed")

    async def start(self) -> None:
        """Start the activation poller (on the running event loop)."""
        if self._task is None:
            self._loop = asyncio.get_running_loop()
            self._wake = asyncio.Event()
            self._task = asyncio.create_task(self._poll(), name="model-cache-poller")

    async def stop(self) -> None:
        """Stop the poller."""
        await cancel_task(self._task)
        self._task = None
        self._loop = self._wake = None


async def cancel_task(task: asyncio.Task | None) -> None:
    """Cancel a background task (the poller, the change listener) and wait for its end."""
    if task is not None:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task


def _now() -> float:
    return time.monotonic()
