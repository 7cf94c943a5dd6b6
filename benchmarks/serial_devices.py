"""Benchmark of the serial drivers.

1. Codec throughput: NMEA bytes → verified sentences → DPT/DBT/MTW dataclasses,
   fed in 4 kB chunks (target >= 50,000 sentences/s).
2. Latency over a real pty at 38400 baud and 10 Hz: from the last byte written on
   the pty's master to the sample queued by :class:`DepthSession` (target p99 <= 5 ms).
   The writer paces each sentence at 38400 baud (8N1: 3840 bytes/s) in 8-byte
   chunks, as a USB serial adapter delivers them; the clock is read just before
   the write of the last chunk. Reported: to the arrival stamp taken in the
   reader thread (``t_mono_ns``) and to the sample being queued in the event loop.

Usage: ``python benchmarks/serial_devices.py [--seconds 20] [--sentences 50000] [--json]``
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import tempfile
import threading
import time
import tty
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path and its own name
# ("drivers") would shadow the package it measures.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from drivers.depth import DepthReading, DepthSession  # noqa: E402
from drivers.nmea import NmeaDecoder  # noqa: E402
from drivers.session import PortConfig, SessionState  # noqa: E402
from drivers.sounder import Dbt, Dpt, Mtw, decode_sounder  # noqa: E402

BAUD = 38400
RATE_HZ = 10.0


def codec_throughput(n: int) -> dict[str, float]:
    msgs = []
    for i in range(n):
        d = round(1 + (i % 400) / 10, 2)
        msgs.append((Dpt("SD", d, 0.5), Dbt("SD", round(d / 0.3048, 1), d, round(d / 1.8288, 2)),
                     Mtw("SD", 15.5))[i % 3].to_bytes())
    stream = b"".join(msgs)
    chunks = [stream[i : i + 4096] for i in range(0, len(stream), 4096)]
    # Wall time and CPU time of this thread, best of three: on a machine shared
    # with other jobs the wall figure drops with the load, the CPU figure does not.
    best = {"frame_wall": 1e9, "frame_cpu": 1e9, "full_wall": 1e9, "full_cpu": 1e9}
    for _ in range(3):
        d = NmeaDecoder()
        t0, c0 = time.perf_counter(), time.thread_time()
        for c in chunks:
            d.feed(c)
        best["frame_wall"] = min(best["frame_wall"], time.perf_counter() - t0)
        best["frame_cpu"] = min(best["frame_cpu"], time.thread_time() - c0)
        assert d.sentences == n, (d.sentences, n)
        d = NmeaDecoder()
        t0, c0 = time.perf_counter(), time.thread_time()
        count = 0
        for c in chunks:
            for s in d.feed(c):
                if decode_sounder(s) is not None:
                    count += 1
        best["full_wall"] = min(best["full_wall"], time.perf_counter() - t0)
        best["full_cpu"] = min(best["full_cpu"], time.thread_time() - c0)
        assert count == n
    return {
        "sentences": n,
        "bytes": len(stream),
        "framing_checksum_per_s": n / best["frame_wall"],
        "framing_checksum_per_cpu_s": n / best["frame_cpu"],
        "full_decode_per_s": n / best["full_wall"],
        "full_decode_per_cpu_s": n / best["full_cpu"],
    }


def _pct(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q * (len(values) - 1))))]


async def pty_latency(seconds: float) -> dict[str, float]:
    master, slave = os.openpty()
    tty.setraw(slave)
    link = Path(tempfile.mkdtemp(prefix="riverine-bench-")) / "sounder"
    os.symlink(os.ttyname(slave), link)
    session = DepthSession(PortConfig(str(link), baudrate=BAUD, silent_after_s=5))
    written: dict[str, int] = {}
    stamp_ms: list[float] = []
    queued_ms: list[float] = []

    def on_item(item: object) -> None:
        if isinstance(item, DepthReading):
            now = time.monotonic_ns()
            t_last = written.get(item.sentence)
            if t_last is not None:
                stamp_ms.append((item.t_mono_ns - t_last) / 1e6)
                queued_ms.append((now - t_last) / 1e6)

    session.add_listener(on_item)
    stop = threading.Event()
    byte_s = 10 / BAUD  # 8N1: ten bit times per byte

    def writer() -> None:
        n = 0
        next_t = time.monotonic()
        while not stop.is_set():
            next_t += 1 / RATE_HZ
            wire = Dpt("SD", round(2 + (n % 500) / 100, 2), 0.5).to_bytes()
            text = wire[:-2].decode()
            n += 1
            chunks = [wire[i : i + 8] for i in range(0, len(wire), 8)]
            for k, chunk in enumerate(chunks):
                if k == len(chunks) - 1:
                    written[text] = time.monotonic_ns()
                os.write(master, chunk)
                time.sleep(len(chunk) * byte_s)
            time.sleep(max(0.0, next_t - time.monotonic()))

    async with session:
        deadline = time.monotonic() + 3
        while session.status.state is not SessionState.CONNECTED:
            if time.monotonic() > deadline:
                raise RuntimeError("pty did not open within 3 s")
            await asyncio.sleep(0.01)
        thread = threading.Thread(target=writer, name="bench-sounder", daemon=True)
        thread.start()
        await asyncio.sleep(seconds)
        stop.set()
        await asyncio.to_thread(thread.join, 2)
        await asyncio.sleep(0.1)
        stats = session.statistics()
    os.close(master)
    os.close(slave)
    link.unlink()
    out = {"samples": float(len(queued_ms)), "sentences_parsed": float(stats.parsed)}
    for name, values in (("stamp", stamp_ms), ("queued", queued_ms)):
        out[f"{name}_p50_ms"] = statistics.median(values)
        out[f"{name}_p99_ms"] = _pct(values, 0.99)
        out[f"{name}_max_ms"] = max(values)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="latency run length (default 20)")
    ap.add_argument("--sentences", type=int, default=50_000, help="codec sentences (default 50000)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    codec = codec_throughput(args.sentences)
    latency = asyncio.run(pty_latency(args.seconds))
    if args.json:
        print(json.dumps({"codec": codec, "latency": latency}, indent=2))
        return 0
    rows = [
        ("codec: framing + checksum (wall)", f"{codec['framing_checksum_per_s']:,.0f} sentences/s", ""),
        ("codec: framing + checksum (CPU)", f"{codec['framing_checksum_per_cpu_s']:,.0f} sentences/s", ""),
        ("codec: + DPT/DBT/MTW fields (wall)", f"{codec['full_decode_per_s']:,.0f} sentences/s", ">= 50,000/s"),
        ("codec: + DPT/DBT/MTW fields (CPU)", f"{codec['full_decode_per_cpu_s']:,.0f} sentences/s", ">= 50,000/s"),
        (f"pty {BAUD} baud {RATE_HZ:g} Hz: samples", f"{latency['samples']:.0f}", ""),
        ("last byte -> arrival stamp p50", f"{latency['stamp_p50_ms']:.3f} ms", ""),
        ("last byte -> arrival stamp p99", f"{latency['stamp_p99_ms']:.3f} ms", ""),
        ("last byte -> queued sample p50", f"{latency['queued_p50_ms']:.3f} ms", ""),
        ("last byte -> queued sample p99", f"{latency['queued_p99_ms']:.3f} ms", "<= 5 ms"),
        ("last byte -> queued sample max", f"{latency['queued_max_ms']:.3f} ms", ""),
    ]
    width = max(len(r[0]) for r in rows)
    print(f"{'measure':{width}}  {'result':>22}  target")
    for name, value, target in rows:
        print(f"{name:{width}}  {value:>22}  {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
