"""An upload's body off the request: JSON parsed while it arrives, and how many uploads
validate, encode and store at once.

The body is read chunk by chunk and handed to the parser in batches of `FEED_BYTES` on a
worker thread (parsing is CPU work, kept off the event loop that serves the streams);
while a batch is parsed uvicorn stops reading that socket past its 64 KiB high-water mark,
so an upload holds its arrays, a batch and that buffer, never its whole body.

After parsing, an upload's canonical form, its encoding and its insert take transient
copies of its samples (mg values, the npz, the driver's buffer): a few times its arrays.
They are CPU-bound, so running more of them at once than there are cores gains nothing
but memory; `UploadLimits.storing` bounds them per process.

Parsed arrays are the floor of an upload's memory (8 bytes a number, 4 MB for a
100,000-sample run with t_s, three axes and temperature), so fifty at once still took
620 MB: `UploadLimits.reading` lets `settings.max_concurrent_uploads` uploads read their bodies
at once, and one key at most `settings.upload_slots_per_key` of them; the others wait before
reading a byte, holding no more than their sockets' buffers. A client that sends its body
slowly holds its slot meanwhile, but only its key's, and only until the body's time bounds
(service.platform.middleware, 408) free it (a buffering proxy in front, as most are by
default, hands the service whole bodies).

The body arrives here already decoded and bounded (gzip inflated, the size and time limits
applied) by service.platform.middleware.BodyLimitMiddleware, which every body goes through.
"""

from __future__ import annotations

import os
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass

import anyio
from fastapi import Request

from service.platform.auth import Principal
from service.platform.ratelimit import limit_key
from service.platform.settings import Settings
from service.schemas.runs import RunUpload
from service.upload.json_parser import UploadJsonParser

#: Bytes of body parsed per thread hop: large enough that the hop (~0.1 ms) is noise next
#: to the parse (~15 ms), small enough that fifty uploads' batches are a few MB.
FEED_BYTES = 256 * 1024


async def read_json_upload(
    request: Request, model: type[RunUpload] = RunUpload, max_samples: int | None = None
) -> UploadJsonParser:
    """The request's JSON body fed to a new parser as it arrives (422 problem as soon as it
    is not JSON, 413 as soon as a sample array passes `max_samples`); call `finish()` on
    the result for the body as a `model`."""
    parser = UploadJsonParser(model, max_samples)
    batch: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        batch.append(chunk)
        size += len(chunk)
        if size >= FEED_BYTES:
            await anyio.to_thread.run_sync(parser.feed, b"".join(batch))
            batch, size = [], 0
    if batch:
        await anyio.to_thread.run_sync(parser.feed, b"".join(batch))
    return parser


class UploadSlots:
    """`total` uploads reading at once, at most `per_key` of them of one key (by its rate
    limit bucket: a stored key's id, or the admin token). A key waits for a slot of its own
    before it waits for one of the total, so its queue holds none of the others'."""

    def __init__(self, total: int, per_key: int) -> None:
        self.total = anyio.CapacityLimiter(total)
        self.per_key = per_key
        self._keys: dict[str, anyio.CapacityLimiter] = {}

    @asynccontextmanager
    async def hold(self, principal: Principal) -> AsyncIterator[None]:
        """A slot for one upload of `principal`'s key, for the block's length."""
        key = limit_key(principal)
        limiter = self._keys.get(key)
        if limiter is None:
            limiter = self._keys[key] = anyio.CapacityLimiter(self.per_key)
        try:
            async with limiter, self.total:
                yield
        finally:
            # the key's limiter lives while someone holds or awaits it: keys come and go
            if not limiter.borrowed_tokens and not limiter.statistics().tasks_waiting:
                self._keys.pop(key, None)


@dataclass(frozen=True)
class UploadLimits:
    """A process's bounds on uploads: `reading` their bodies and parsing them at once
    (`settings.max_concurrent_uploads`, `settings.upload_slots_per_key` of one key), and
    `storing` (validating, encoding, inserting) at once: one per core, at least 2 so that
    one upload waiting on the database does not idle a core. Made in the app's lifespan,
    inside the event loop that uses them."""

    reading: UploadSlots
    storing: anyio.CapacityLimiter

    @classmethod
    def for_settings(cls, settings: Settings) -> UploadLimits:
        return cls(
            reading=UploadSlots(settings.max_concurrent_uploads, settings.upload_slots_per_key),
            storing=anyio.CapacityLimiter(max(2, os.cpu_count() or 1)),
        )
