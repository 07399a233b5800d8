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
at once; the others wait before reading a byte, holding no more than their sockets'
buffers. A client that sends its body slowly holds its slot meanwhile (a buffering proxy
in front, as most are by default, hands the service whole bodies).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import anyio
from fastapi import Request

from service.platform.settings import Settings
from service.upload.json_parser import UploadJsonParser

#: Bytes of body parsed per thread hop: large enough that the hop (~0.1 ms) is noise next
#: to the parse (~15 ms), small enough that fifty uploads' batches are a few MB.
FEED_BYTES = 256 * 1024


async def read_json_upload(request: Request) -> UploadJsonParser:
    """The request's JSON body fed to a new parser as it arrives (422 problem as soon as it
    is not JSON); call `finish()` on the result for the upload."""
    parser = UploadJsonParser()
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


@dataclass(frozen=True)
class UploadLimits:
    """A process's bounds on uploads: `reading` their bodies and parsing them at once
    (`settings.max_concurrent_uploads`), and `storing` (validating, encoding, inserting) at
    once: one per core, at least 2 so that one upload waiting on the database does not
    idle a core. Made in the app's lifespan, inside the event loop that uses them."""

    reading: anyio.CapacityLimiter
    storing: anyio.CapacityLimiter

    @classmethod
    def for_settings(cls, settings: Settings) -> UploadLimits:
        return cls(
            reading=anyio.CapacityLimiter(settings.max_concurrent_uploads),
            storing=anyio.CapacityLimiter(max(2, os.cpu_count() or 1)),
        )
