"""A TCP relay that delays every byte by 2 ms ± 0.5 ms: the added latency of a link between
two routers on separate hosts, where the kernel has no ``netem`` (docs/deployment.md).

Each direction of each connection is a FIFO: a chunk read at ``arrival_s`` is written at
``max(previous release, arrival_s + delay)``, ``delay`` drawn uniformly from
``[delay_ms - jitter_ms, delay_ms + jitter_ms]`` by a RNG seeded from ``--seed``, the
connection's number and the direction. So the stream is never reordered and no chunk
leaves early; a burst queues behind its predecessor, as on a real link. The loop runs on a
``select()`` selector, whose timeouts have µs resolution (epoll's have 1 ms). On SIGTERM or
SIGINT it prints one line per direction (chunks, bytes, the realised delay: write time less
arrival, min, p50 and max in ms) and exits 0.

    python -m services.router.delay_proxy --listen 10.0.0.1:7448 --to 127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import random
import selectors
import signal
import statistics
import sys
from collections.abc import Sequence

from qddhand.services.shell.config import fifo_priority_arg
from qddhand.services.shell.log import service_log
from qddhand.services.shell.pacer import apply_realtime_policy

CHUNK_BYTES = 65536
#: Above the services' loops when they run FIFO (``rt_priority``, 50 in the docs and benches):
#: a wire takes no CPU from the hosts it joins, so its emulation must not queue behind them.
WIRE_PRIORITY = 80


class ReleaseSchedule:
    """When each chunk of one direction leaves (s, on the caller's clock)."""

    def __init__(self, delay_s: float, jitter_s: float, rng: random.Random) -> None:
        self.delay_s, self.jitter_s, self.rng = delay_s, jitter_s, rng
        self.last_s = float("-inf")

    def release(self, arrival_s: float) -> float:
        d = self.delay_s + self.rng.uniform(-self.jitter_s, self.jitter_s)
        self.last_s = max(self.last_s, arrival_s + d)
        return self.last_s


class Direction:
    """One direction of one connection: its schedule and what it delayed (s)."""

    def __init__(self, name: str, schedule: ReleaseSchedule) -> None:
        self.name, self.schedule = name, schedule
        self.chunks = self.bytes = 0
        self.delays_s: list[float] = []

    def summary(self) -> str:
        if not self.delays_s:
            return f"{self.name}: 0 chunks"
        ms = [x * 1e3 for x in (min(self.delays_s), statistics.median(self.delays_s))]
        ms.append(max(self.delays_s) * 1e3)
        return (
            f"{self.name}: {self.chunks} chunks, {self.bytes} bytes, "
            "delay min/p50/max {:.2f}/{:.2f}/{:.2f} ms".format(*ms)
        )


async def _pump(r: asyncio.StreamReader, w: asyncio.StreamWriter, d: Direction) -> None:
    """Relay r to w: each chunk read is queued with its release time and written once due,
    together with every other chunk due by then (one write for a burst)."""
    loop = asyncio.get_running_loop()
    queue: collections.deque = collections.deque()  # (arrival, release, data; b"" = EOF)
    more = asyncio.Event()

    async def read() -> None:
        while data := await r.read(CHUNK_BYTES):
            t = loop.time()
            queue.append((t, d.schedule.release(t), data))
            more.set()
        queue.append((loop.time(), float("-inf"), b""))
        more.set()

    reader = asyncio.create_task(read())
    try:
        while True:
            while not queue:
                more.clear()
                await more.wait()
            if (wait := queue[0][1] - loop.time()) > 0:
                await asyncio.sleep(wait)
            now, batch = loop.time(), []
            while queue and queue[0][1] <= now and queue[0][2]:
                arrival, _, data = queue.popleft()
                batch.append(data)
                d.delays_s.append(now - arrival)
                d.bytes += len(data)
            d.chunks += len(batch)
            if batch:
                w.write(b"".join(batch))
                await w.drain()
            if queue and not queue[0][2]:  # the other side closed: pass the EOF on
                w.write_eof()
                return
    finally:
        reader.cancel()


class Proxy:
    def __init__(self, target: tuple[str, int], delay_s: float, jitter_s: float, seed: int):
        self.target, self.delay_s, self.jitter_s, self.seed = target, delay_s, jitter_s, seed
        self.directions: list[Direction] = []
        self.connections = 0

    def _direction(self, n: int, name: str) -> Direction:
        rng = random.Random(f"{self.seed}:{n}:{name}")
        d = Direction(f"connection {n} {name}", ReleaseSchedule(self.delay_s, self.jitter_s, rng))
        self.directions.append(d)
        return d

    async def handle(self, cr: asyncio.StreamReader, cw: asyncio.StreamWriter) -> None:
        n = self.connections
        self.connections += 1
        try:
            tr, tw = await asyncio.open_connection(*self.target)
        except OSError:
            cw.close()
            return
        pumps = [
            asyncio.create_task(_pump(cr, tw, self._direction(n, "to target"))),
            asyncio.create_task(_pump(tr, cw, self._direction(n, "from target"))),
        ]
        try:
            # one side closing or failing (a cut link) ends both: the routers reconnect
            await asyncio.wait(pumps, return_when=asyncio.FIRST_EXCEPTION)
        except asyncio.CancelledError:
            pass  # the proxy stops (a cancelled handler is an error to asyncio's streams)
        finally:
            for t in pumps:
                t.cancel()
            for w in (cw, tw):
                w.close()


def _address(s: str) -> tuple[str, int]:
    host, sep, port = s.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"{s!r} is not HOST:PORT")
    return host, int(port)


def _ms(s: str) -> float:
    v = float(s)
    if not 0 <= v < 1000:
        raise argparse.ArgumentTypeError(f"{s!r} must be a number of ms in [0, 1000)")
    return v


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (the project's user errors)
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = _Parser(
        prog="python -m services.router.delay_proxy",
        description=__doc__.split("\n\n", 1)[0],
    )
    p.add_argument("--listen", type=_address, required=True, help="HOST:PORT to listen on")
    p.add_argument("--to", type=_address, required=True, help="HOST:PORT to relay to")
    p.add_argument("--delay-ms", type=_ms, default=2.0, help="mean added delay (default 2)")
    p.add_argument("--jitter-ms", type=_ms, default=0.5, help="± uniform spread (default 0.5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the delays (default 0)")
    p.add_argument(
        "--rt-priority",
        type=fifo_priority_arg,
        default=WIRE_PRIORITY,
        metavar="0-99",
        help=f"SCHED_FIFO priority, above the services' loops, so the hosts' CPU load does "
        f"not delay the emulated wire; 0 or no permission: normal (default {WIRE_PRIORITY})",
    )
    a = p.parse_args(argv)
    if a.jitter_ms > a.delay_ms:
        p.error("--jitter-ms must not exceed --delay-ms (a delay is never negative)")
    return a


async def serve(a: argparse.Namespace) -> Proxy:
    proxy = Proxy(a.to, a.delay_ms / 1e3, a.jitter_ms / 1e3, a.seed)
    server = await asyncio.start_server(proxy.handle, *a.listen)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    print(f"relaying {a.listen[0]}:{a.listen[1]} -> {a.to[0]}:{a.to[1]}", flush=True)
    async with server:
        await stop.wait()
    others = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
    for t in others:
        t.cancel()
    await asyncio.gather(*others, return_exceptions=True)
    return proxy


def main(argv: Sequence[str] | None = None) -> int:
    a = parse_args(argv)
    apply_realtime_policy(service_log("delay-proxy", "info"), a.rt_priority, "")  # one thread
    loop = asyncio.SelectorEventLoop(selectors.SelectSelector())
    try:
        proxy = loop.run_until_complete(serve(a))
    except OSError as e:
        print(f"error: cannot listen on {a.listen[0]}:{a.listen[1]}: {e.strerror}", file=sys.stderr)
        return 2
    finally:
        loop.close()
    for d in proxy.directions:
        print(d.summary(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
