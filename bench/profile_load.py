"""Profile the server under a load: py-spy on the `drift serve` pid.

    python -m bench.profile_load stream [--format json] [--uvicorn "..."] --out prof.txt
    python -m bench.profile_load stream --port dataplane --streams 256 --frame 10 --in-flight 1
    python -m bench.profile_load upload --out prof.txt

Writes py-spy's collapsed stacks (`--format raw`) and prints the top functions by own
and by total samples.
"""

from __future__ import annotations

import argparse
import collections
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from bench.loadgen import LoadSpec, drift_server, run_load


def top(collapsed: Path, n: int = 25) -> str:
    own: collections.Counter[str] = collections.Counter()
    total: collections.Counter[str] = collections.Counter()
    all_samples = 0
    for line in collapsed.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack:
            continue
        c = int(count)
        all_samples += c
        frames = stack.split(";")
        own[frames[-1]] += c
        for f in set(frames):
            total[f] += c
    out = [f"{all_samples} samples", "-- own --"]
    out += [f"{100 * c / all_samples:5.1f}%  {f}" for f, c in own.most_common(n)]
    out += ["-- total --"]
    out += [f"{100 * c / all_samples:5.1f}%  {f}" for f, c in total.most_common(n)]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("what", choices=["stream", "upload"])
    p.add_argument("--format", dest="fmt", default="binary")
    p.add_argument("--denoise", default="off")
    p.add_argument("--streams", type=int, default=64)
    p.add_argument("--frame", type=int, default=256)
    p.add_argument("--rate", type=float, default=None, help="samples/s per stream")
    p.add_argument("--duration", type=float, default=8.0)
    p.add_argument("--uvicorn", default=None)
    p.add_argument("--port", default="api", choices=["api", "dataplane"], help="streams' port")
    p.add_argument("--in-flight", type=int, default=None, help="frames in flight per stream")
    p.add_argument("--clients", type=int, default=2, help="load generator processes")
    p.add_argument("--native", action="store_true", help="py-spy --native (C frames too)")
    p.add_argument("--delay", type=float, default=0.0, help="start py-spy after (connects)")
    p.add_argument("--out", default="profile.txt")
    args = p.parse_args(argv)
    out = Path(args.out)
    extra = args.uvicorn.split() if args.uvicorn else None
    spy = Path(sys.executable).with_name("py-spy")
    with tempfile.TemporaryDirectory() as tmp, drift_server(tmp, uvicorn_args=extra) as srv:
        srv.train_device("LOAD-1")
        cmd = [str(spy), "record", "--pid", str(srv.pid), "--format", "raw", "-o", str(out)]
        cmd += ["--duration", str(int(args.duration)), "--rate", "200", "--nonblocking"]
        cmd += ["--native"] if args.native else []
        recorder: list[subprocess.Popen] = []
        timer = threading.Timer(
            args.delay,
            lambda: recorder.append(
                subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            ),
        )
        timer.start()
        if args.what == "stream":
            spec = LoadSpec(
                streams=args.streams,
                frame=args.frame,
                rate_hz=args.rate,
                in_flight=args.in_flight or (8 if args.rate else 4),
                processes=args.clients,
                fmt=args.fmt,
                denoise=args.denoise,
                duration_s=args.duration + 2 + args.delay,
            )
            print(run_load(srv.via(args.port), spec).summary())
        else:
            from bench.bench_load import upload_load

            stop = threading.Event()
            print(upload_load(srv, n_runs=50, n_samples=100_000, stop=stop))
        timer.join()
        recorder[0].wait(timeout=120)
    print(top(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
