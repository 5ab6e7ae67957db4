"""A TCP relay that delays every byte by a fixed time each way: link delay without netem.

This kernel has no ``sch_netem``, so ``tc qdisc ... netem delay`` is not
available; a TCP link (here, router to router over TLS, which the relay passes
through untouched) gets its delay from this relay instead. Each direction keeps
its byte order: a chunk read at t is written at t + delay, after every chunk read
before it.

    python tests/integration/delay_relay.py --listen HOST:PORT --to HOST:PORT --delay-ms 50

Prints ``relay listening on HOST:PORT`` once it accepts connections.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import time


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


async def _pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                delay_s: float) -> None:
    """Copy reader to writer, each chunk delay_s after it was read (order kept)."""
    queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

    async def read() -> None:
        while chunk := await reader.read(65536):
            queue.put_nowait((time.monotonic() + delay_s, chunk))
        queue.put_nowait((time.monotonic() + delay_s, b""))

    async def write() -> None:
        while True:
            due, chunk = await queue.get()
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            if not chunk:
                break
            writer.write(chunk)
            await writer.drain()

    reading = asyncio.create_task(read())
    try:
        await write()
    finally:
        reading.cancel()
        with contextlib.suppress(Exception):
            writer.close()


async def _serve(listen: tuple[str, int], target: tuple[str, int], delay_s: float) -> None:
    async def handle(down_r: asyncio.StreamReader, down_w: asyncio.StreamWriter) -> None:
        try:
            up_r, up_w = await asyncio.open_connection(*target)
        except OSError:
            down_w.close()
            return
        await asyncio.gather(_pump(down_r, up_w, delay_s), _pump(up_r, down_w, delay_s),
                             return_exceptions=True)

    server = await asyncio.start_server(handle, *listen)
    print(f"relay listening on {listen[0]}:{listen[1]}", flush=True)
    async with server:
        await server.serve_forever()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--listen", type=_address, required=True, metavar="HOST:PORT")
    p.add_argument("--to", type=_address, required=True, metavar="HOST:PORT")
    p.add_argument("--delay-ms", type=float, required=True, help="added delay each way, ms")
    ns = p.parse_args()
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(_serve(ns.listen, ns.to, ns.delay_ms / 1e3))


if __name__ == "__main__":
    main()
