"""Time limits for slow clients: request headers, request bodies, idle connections.

uvicorn closes an idle keep-alive connection (``timeout_keep_alive``) and caps the
connections and tasks it serves (``limit_concurrency``: more are answered 503), but it
has no deadline for a request's headers or its body: a client that opens a connection
and sends a header line now and then, or a body byte now and then, holds a connection
(and, for a body, a worker thread waiting on it) for as long as it likes. Thousands of
such clients held every connection of the server open. Two limits close that:

- **headers**: :func:`header_deadline_protocol` wraps uvicorn's HTTP protocol class; a
  connection whose request headers are not complete ``header_timeout_s`` after its first
  byte (or after it was opened) is closed. A connection upgraded to a WebSocket is no
  longer this protocol's and is left alone.
- **bodies**: :class:`BodyDeadline`, pure ASGI, used by :class:`server.http.limits.BodyGate`:
  each part of a body must arrive within ``body_idle_timeout_s`` of the previous one and
  the whole body within ``body_timeout_s``; else the request is answered 408.

:func:`uvicorn_options` gives ``talus serve`` (and ``--simulate``) uvicorn's settings
from :class:`server.settings.Settings`.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from starlette.exceptions import HTTPException


class BodyTimeout(HTTPException):
    """A request body that came too slowly (answered 408)."""

    def __init__(self, what: str):
        super().__init__(408, detail=f"the request body came too slowly ({what}): nothing "
                                     "was stored", headers={"Connection": "close"})


class BodyDeadline:
    """Wrap an ASGI ``receive`` so that a body comes in time (else :class:`BodyTimeout`)."""

    def __init__(self, receive, idle_s: float, total_s: float):
        self.receive = receive
        self.idle_s = idle_s
        self.deadline = time.monotonic() + total_s
        self.total_s = total_s

    async def __call__(self):
        left = self.deadline - time.monotonic()
        if left <= 0:
            raise BodyTimeout(f"more than {self.total_s:g} s in all")
        wait = min(self.idle_s, left)
        try:
            return await asyncio.wait_for(self.receive(), wait)
        except TimeoutError:
            what = (f"nothing for {self.idle_s:g} s" if wait == self.idle_s
                    else f"more than {self.total_s:g} s in all")
            raise BodyTimeout(what) from None


def header_deadline_protocol(base: type, header_timeout_s: float) -> type:
    """``base`` (a uvicorn HTTP protocol class) with a deadline on request headers."""

    class HeaderDeadline(base):
        _talus_timer: asyncio.TimerHandle | None = None

        def _talus_waiting(self) -> bool:
            cycle = getattr(self, "cycle", None)
            return cycle is None or cycle.response_complete

        def _talus_arm(self) -> None:
            if self._talus_timer is None:
                self._talus_timer = asyncio.get_running_loop().call_later(
                    header_timeout_s, self._talus_expired)

        def _talus_disarm(self) -> None:
            if self._talus_timer is not None:
                self._talus_timer.cancel()
                self._talus_timer = None

        def _talus_expired(self) -> None:
            self._talus_timer = None
            transport = self.transport
            if (transport.is_closing() or transport.get_protocol() is not self
                    or not self._talus_waiting()):
                return
            transport.close()

        def connection_made(self, transport) -> None:
            super().connection_made(transport)
            self._talus_arm()

        def data_received(self, data: bytes) -> None:
            if self._talus_waiting():
                self._talus_arm()           # a new request's first bytes (or more of them)
            super().data_received(data)
            if not self._talus_waiting() or self.transport.get_protocol() is not self:
                self._talus_disarm()        # headers complete, or upgraded

        def connection_lost(self, exc) -> None:
            self._talus_disarm()
            super().connection_lost(exc)

    HeaderDeadline.__name__ = f"HeaderDeadline{base.__name__}"
    return HeaderDeadline


def uvicorn_options(settings) -> dict[str, Any]:
    """uvicorn.Config keyword arguments: the header deadline, the idle keep-alive time,
    the connection cap."""
    from uvicorn.protocols.http.auto import AutoHTTPProtocol
    return {"http": header_deadline_protocol(AutoHTTPProtocol, settings.header_timeout_s),
            "timeout_keep_alive": int(max(1, settings.keep_alive_timeout_s)),
            "limit_concurrency": settings.max_connections}
