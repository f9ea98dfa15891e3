"""``apg rsu``: the daemon in one process — the bus the settings ask for, and the app
(:func:`service.app.create_app`) under uvicorn.

SIGINT or SIGTERM asks the server to stop: it stops accepting connections, the app's
lifespan stops the ticker and closes the transports, and the process exits 0 (uvicorn
alone would re-raise the signal after its graceful shutdown and die of it).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import signal
from collections.abc import Iterator

import uvicorn

from service.app import create_app
from service.bus import Bus
from service.config import Settings
from service.errors import Fatal

__all__ = ["make_bus", "serve"]

log = logging.getLogger("apg.rsu")


def make_bus(settings: Settings) -> Bus:
    """The transports the settings ask for: Zenoh, Redis, or both behind one bus."""
    buses: list[Bus] = []
    inbox_max = settings.registry.inbox_max
    z = settings.zenoh
    if z.enabled:
        from service.bus.zenoh import ZenohBus, ZenohTls
        from service.config import DEFAULT_ZENOH_LISTEN

        tls = None
        if z.tls_ca is not None and z.tls_cert is not None and z.tls_key is not None:
            tls = ZenohTls(str(z.tls_ca), str(z.tls_cert), str(z.tls_key))
        access = None
        if z.access_file is not None:
            try:
                access = json.loads(z.access_file.read_text())
            except (OSError, ValueError) as exc:
                raise Fatal(f"zenoh access file {z.access_file}: {exc}") from None

        listen = z.listen
        if not listen and not z.connect:
            listen = [DEFAULT_ZENOH_LISTEN]
        buses.append(
            ZenohBus(
                settings.rsu_id,
                listen=listen,
                connect=z.connect,
                mode=z.mode,
                inbox_max=inbox_max,
                max_bytes=settings.max_message_bytes,
                max_publishers=z.max_publishers,
                tls=tls,
                access=access,
            )
        )
    r = settings.redis
    if r.url is not None:
        from service.bus.redis import RedisBus

        buses.append(
            RedisBus(
                settings.rsu_id,
                r.url,
                stream_maxlen=r.state_stream_maxlen,
                plan_history=settings.plan_history,
                block_ms=r.block_ms,
                inbox_max=inbox_max,
                max_bytes=settings.max_message_bytes,
                retry_for_s=r.retry_for_s,
                approximate_trim=r.approximate_trim,
            )
        )
    if not buses:
        raise Fatal("no transport: enable Zenoh or give --redis-url")
    if len(buses) == 1:
        return buses[0]
    from service.bus.fanout import FanoutBus

    return FanoutBus(buses)


def serve(settings: Settings) -> int:
    """Run the RSU until SIGINT/SIGTERM; the exit code."""
    for line in settings.open_ingresses():  # only with --insecure: else no settings
        log.warning("--insecure: %s", line)
    try:
        bus = make_bus(settings)
        app = create_app(settings, bus)
    except Fatal as exc:  # e.g. an unreadable token file: one clear line
        log.error("%s", exc)
        return 1
    config = uvicorn.Config(
        app,
        host=settings.http.host,
        port=settings.http.port,
        log_level="warning",
        lifespan="on",
        ws_max_size=settings.http.ws_max_bytes,
    )
    server = _Server(config)
    try:
        asyncio.run(_serve(server))
    except Fatal as exc:
        log.error("%s", exc)
        return 1
    return 0 if server.started else 1


class _Server(uvicorn.Server):
    """uvicorn's server with the signals left to :func:`_serve`."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


async def _serve(server: uvicorn.Server) -> None:
    loop = asyncio.get_running_loop()

    def stop(sig: signal.Signals) -> None:
        log.info("%s: shutting down", sig.name)
        server.should_exit = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop, sig)
    try:
        await server.serve()
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
