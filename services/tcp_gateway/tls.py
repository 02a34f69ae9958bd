"""TLS to headsets on non-blocking ``ssl.SSLSocket``s: one C call encrypts and sends a frame.

asyncio's own TLS transport (and uvloop's) runs every record through a pair of memory BIOs in
Python: for 100 headsets at 20 Hz plus their 72 Hz poses that is most of the gateway's TLS cost
(``arcas bench gateway --tls`` against ``--tls --tls-engine asyncio``). An ``SSLSocket`` does the
record work inside OpenSSL, with the socket as its BIO. The transport below is the small part of
asyncio's ``Transport`` the gateway uses (write with high/low water marks and pause/resume, close
after the buffer, abort, extra info); the TLS itself is Python's ``ssl`` module, nothing hand-made.

OpenSSL's rule for a non-blocking write that could not finish (``SSLWantWriteError``): retry with
the same bytes. The head of the buffer is therefore retried alone, and only later chunks are joined.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import ssl
from collections import deque
from collections.abc import Callable
from typing import Any

# The errors of a dead or broken peer, after which the connection is gone (never raised out).
_BROKEN = (ssl.SSLError, OSError)
_WOULD_BLOCK = (ssl.SSLWantReadError, ssl.SSLWantWriteError, BlockingIOError, InterruptedError)
_READ_SIZE = 256 * 1024


class TlsTransport(asyncio.Transport):
    """One established TLS connection, driven by the loop's reader and writer callbacks."""

    def __init__(
        self, loop: asyncio.AbstractEventLoop, sock: ssl.SSLSocket, protocol: asyncio.Protocol
    ) -> None:
        super().__init__()
        self._loop = loop
        self._sock = sock
        self._fd = sock.fileno()
        self._protocol = protocol
        self._buffer: deque[bytes] = deque()
        self._buffered = 0
        self._high = 64 * 1024
        self._low = 16 * 1024
        self._writing_paused = False
        self._writer_added = False
        self._reading = True
        self._closing = False
        self._lost = False
        self._extra = {
            "peername": _peername(sock),
            "sockname": sock.getsockname(),
            "socket": sock,
            "ssl_object": sock,
            "peercert": sock.getpeercert(),
            "cipher": sock.cipher(),
        }

    def start(self) -> None:
        self._protocol.connection_made(self)
        if not self._closing:
            self._loop.add_reader(self._fd, self._on_readable)
            if self._sock.pending():  # bytes decrypted with the handshake's last record
                self._loop.call_soon(self._on_readable)

    # --- asyncio.Transport --------------------------------------------------------------------------

    def get_extra_info(self, name: str, default: Any = None) -> Any:
        return self._extra.get(name, default)

    def is_closing(self) -> bool:
        return self._closing

    def is_reading(self) -> bool:
        return self._reading and not self._closing

    def pause_reading(self) -> None:
        if self._reading and not self._closing:
            self._reading = False
            self._loop.remove_reader(self._fd)

    def resume_reading(self) -> None:
        if not self._reading and not self._closing:
            self._reading = True
            self._loop.add_reader(self._fd, self._on_readable)

    def set_write_buffer_limits(self, high: int | None = None, low: int | None = None) -> None:
        high = 64 * 1024 if high is None else high
        low = high // 4 if low is None else low
        if not 0 <= low <= high:
            raise ValueError(f"high ({high}) must be >= low ({low}) must be >= 0")
        self._high, self._low = high, low
        self._check_pause()

    def get_write_buffer_limits(self) -> tuple[int, int]:
        return self._low, self._high

    def get_write_buffer_size(self) -> int:
        return self._buffered

    def write(self, data: bytes | bytearray | memoryview) -> None:
        if self._closing or not data:
            return  # asyncio's transports drop writes after close() too
        if not self._buffer:
            try:
                sent = self._sock.send(data)
            except _WOULD_BLOCK:
                sent = 0
            except _BROKEN as exc:
                self._fail(exc)
                return
            if sent == len(data):
                return
            data = data[sent:]
            self._want_writable()
        self._buffer.append(bytes(data))
        self._buffered += len(data)
        self._check_pause()

    def writelines(self, list_of_data: Any) -> None:
        self.write(b"".join(list_of_data))

    def can_write_eof(self) -> bool:
        return False

    def close(self) -> None:
        """Stop reading; send what is buffered, then close_notify, then close the socket."""
        if self._closing:
            return
        self._closing = True
        self._loop.remove_reader(self._fd)  # open until now: nothing closed it before
        if not self._buffer:
            self._loop.call_soon(self._finish, None)

    def abort(self) -> None:
        """Close at once; what is buffered is dropped."""
        self._fail(None)

    # --- the loop's callbacks -----------------------------------------------------------------------

    def _on_readable(self) -> None:
        if self._closing or not self._reading:
            return
        try:
            data = self._sock.recv(_READ_SIZE)
            while data:
                self._protocol.data_received(data)
                if self._closing or not self._reading or not self._sock.pending():
                    break  # what is still in the kernel wakes the selector again
                data = self._sock.recv(_READ_SIZE)
            else:
                self._eof()
                return
        except _WOULD_BLOCK:
            pass
        except ssl.SSLZeroReturnError:  # the peer's close_notify
            self._eof()
            return
        except _BROKEN as exc:
            self._fail(exc)
            return
        if self._buffer:
            self._on_writable()  # a write that waited on a read can go on now

    def _on_writable(self) -> None:
        while self._buffer:
            head = self._buffer[0]
            try:
                sent = self._sock.send(head)
            except _WOULD_BLOCK:
                break
            except _BROKEN as exc:
                self._fail(exc)
                return
            self._buffered -= sent
            if sent < len(head):
                self._buffer[0] = head[sent:]
                continue
            self._buffer.popleft()
            if len(self._buffer) > 1:  # not under a retry: one write for everything that waited
                joined = b"".join(self._buffer)
                self._buffer.clear()
                self._buffer.append(joined)
        if self._buffer:
            self._want_writable()
        else:
            self._drop_writer()
        self._check_pause()
        if self._closing and not self._buffer:
            self._finish(None)

    # --- helpers ------------------------------------------------------------------------------------

    def _stop_io(self) -> None:
        if self._sock.fileno() >= 0:  # a closed socket's number may already be another's
            self._loop.remove_reader(self._fd)
            self._drop_writer()

    def _want_writable(self) -> None:
        if not self._writer_added:
            self._loop.add_writer(self._fd, self._on_writable)
            self._writer_added = True

    def _drop_writer(self) -> None:
        if self._writer_added:
            self._loop.remove_writer(self._fd)
            self._writer_added = False

    def _check_pause(self) -> None:
        if not self._writing_paused and self._buffered > self._high:
            self._writing_paused = True
            self._protocol.pause_writing()
        elif self._writing_paused and self._buffered <= self._low:
            self._writing_paused = False
            self._protocol.resume_writing()

    def _eof(self) -> None:
        keep_open = self._protocol.eof_received()
        if not keep_open:
            self.close()

    def _fail(self, exc: Exception | None) -> None:
        """Closed at once, buffer dropped; connection_lost(exc) follows on the next loop turn."""
        self._closing = True
        self._stop_io()
        self._buffer.clear()
        self._buffered = 0
        self._close_socket(notify=False)
        self._loop.call_soon(self._connection_lost, exc)

    def _finish(self, exc: Exception | None) -> None:
        if self._lost:
            return
        self._close_socket(notify=True)
        self._connection_lost(exc)

    def _close_socket(self, notify: bool) -> None:
        if self._sock.fileno() < 0:
            return
        if notify:
            with contextlib.suppress(*_BROKEN, ValueError):
                self._sock.unwrap()  # sends close_notify; the peer's own is not waited for
        self._sock.close()

    def _connection_lost(self, exc: Exception | None) -> None:
        if self._lost:
            return
        self._lost = True
        self._protocol.connection_lost(exc)


def _peername(sock: socket.socket) -> Any:
    try:
        return sock.getpeername()
    except OSError:
        return None


class TlsServer:
    """A listening socket whose connections become ``TlsTransport``s after a TLS handshake.

    ``on_handshake_failed(address, reason)`` hears of every connection that never completed one
    (not TLS, a bad hello, the timeout): those are closed having been sent nothing."""

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        listener: socket.socket,
        context: ssl.SSLContext,
        protocol_factory: Callable[[], asyncio.Protocol],
        handshake_timeout_s: float,
        on_handshake_failed: Callable[[str, str], None],
    ) -> None:
        self._loop = loop
        self.sockets = [listener]
        self._context = context
        self._factory = protocol_factory
        self._timeout_s = handshake_timeout_s
        self._on_failed = on_handshake_failed
        self._handshaking: dict[int, tuple[ssl.SSLSocket, asyncio.TimerHandle]] = {}
        listener.setblocking(False)
        loop.add_reader(listener.fileno(), self._accept)

    def close(self) -> None:
        for listener in self.sockets:
            if listener.fileno() >= 0:
                self._loop.remove_reader(listener.fileno())
                listener.close()
        for fd in list(self._handshaking):
            self._give_up(fd, None)

    def _accept(self) -> None:
        listener = self.sockets[0]
        for _ in range(64):  # a burst of connections, not an unbounded loop
            try:
                raw, _ = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. out of file descriptors: the next accept may succeed
                return
            raw.setblocking(False)
            if raw.family in (socket.AF_INET, socket.AF_INET6):
                raw.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock = self._context.wrap_socket(raw, server_side=True, do_handshake_on_connect=False)
            fd = sock.fileno()
            timer = self._loop.call_later(self._timeout_s, self._give_up, fd, "handshake_timeout")
            self._handshaking[fd] = (sock, timer)
            self._loop.add_reader(fd, self._handshake, fd)

    def _handshake(self, fd: int) -> None:
        sock, timer = self._handshaking[fd]
        try:
            sock.do_handshake()
        except ssl.SSLWantReadError:
            self._loop.remove_writer(fd)
            return
        except ssl.SSLWantWriteError:
            self._loop.add_writer(fd, self._handshake, fd)
            return
        except _BROKEN as exc:
            self._give_up(fd, _reason(exc))
            return
        timer.cancel()
        del self._handshaking[fd]
        self._loop.remove_reader(fd)
        self._loop.remove_writer(fd)
        TlsTransport(self._loop, sock, self._factory()).start()

    def _give_up(self, fd: int, reason: str | None) -> None:
        entry = self._handshaking.pop(fd, None)
        if entry is None:
            return
        sock, timer = entry
        timer.cancel()
        self._loop.remove_reader(fd)
        self._loop.remove_writer(fd)
        address = _peername(sock)
        _drain(fd)
        sock.close()
        if reason is not None:
            self._on_failed(str(address[0]) if isinstance(address, tuple) else str(address), reason)


def _drain(fd: int) -> None:
    """Read what the peer sent and nobody will: a socket closed with unread bytes sends a reset,
    and a plain TCP client would see "connection reset" instead of the TLS alert and a clean close."""
    with contextlib.suppress(OSError):
        for _ in range(16):
            if not os.read(fd, 65536):
                return


def _reason(exc: BaseException) -> str:
    if isinstance(exc, ssl.SSLError):
        return f"tls_{(exc.reason or 'error').lower()}"
    return "tls_connection_error"


async def serve_tls(
    protocol_factory: Callable[[], asyncio.Protocol],
    host: str,
    port: int,
    context: ssl.SSLContext,
    *,
    reuse_port: bool = False,
    backlog: int = 128,
    handshake_timeout_s: float = 10.0,
    on_handshake_failed: Callable[[str, str], None] = lambda address, reason: None,
) -> TlsServer:
    """Listen on host:port (the first address it resolves to) and serve TLS on the running loop."""
    loop = asyncio.get_running_loop()
    infos = await loop.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    if not infos:
        raise OSError(f"cannot resolve {host!r}")
    family, _, _, _, address = infos[0]
    listener = socket.create_server(address, family=family, backlog=backlog, reuse_port=reuse_port)
    return TlsServer(loop, listener, context, protocol_factory, handshake_timeout_s, on_handshake_failed)
