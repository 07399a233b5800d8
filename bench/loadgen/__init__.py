"""Load generator for `WS /v1/devices/{serial}/stream`.

K client processes (multiprocessing), each an asyncio loop with its share of N device
streams (bench/wsclient.py: a lean RFC 6455 client driven by callbacks). Every stream
sends frames of `frame` samples, JSON or binary, either as fast as the server answers
(`in_flight` frames pipelined) or paced at `rate_hz` samples per second, for `duration_s`
seconds after all streams are connected; then `stop`. Reported: aggregate samples/s and
frames/s, round trip per frame (p50/p99/max), server CPU and peak RSS (psutil on the
server pid), errors.

Bookkeeping, on every frame: the answer's seq is the next one sent (exactly once, in
order) and its times are exactly the next samples sent (nothing lost, duplicated or
reordered, also in `lag` mode where answers trail by G samples); at the end every sent
sample was answered. Numbers: every `verify_every`-th frame of every stream (denoise
`off`) is kept and checked after the load against `POST /compensate` of the same samples
(compensation is elementwise there, so a subset compensates the same); in `lag` mode the
first streams keep everything and are replayed through `StreamCompensator` with the same
artifact (loaded from the server's database) and the same frame cuts.

Modules: `servers` (a drift serve or the echo, until ready), `traffic` (the spec, the
samples, the frames on the wire), `checker` (every answer's bookkeeping), `client` (the
client processes), `probes` (the machine during a run), `load` (one load end to end).

    from bench.loadgen import LoadSpec, drift_server, run_load
    with drift_server(tmpdir) as srv:
        serial = srv.train_device("LOAD-1")
        result = run_load(srv, LoadSpec(streams=64, frame=256), serial)
"""

from bench.loadgen.client import GeneratedStream
from bench.loadgen.load import LoadResult, run_load
from bench.loadgen.probes import cpu_times, gc_full_between, steal_between
from bench.loadgen.servers import TOKEN, Server, drift_server, echo_server, free_port
from bench.loadgen.traffic import FS_HZ, LoadSpec, make_pool

__all__ = [
    "FS_HZ",
    "TOKEN",
    "GeneratedStream",
    "LoadResult",
    "LoadSpec",
    "Server",
    "cpu_times",
    "drift_server",
    "echo_server",
    "free_port",
    "gc_full_between",
    "make_pool",
    "run_load",
    "steal_between",
]
