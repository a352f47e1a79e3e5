"""A deliberately strict MJPEG reader for the server tests, independent of the backend's.

It reads exactly the framing the server promises (delimiter line, headers, blank line,
Content-Length bytes, CRLF) and fails loudly on anything else.
"""

from __future__ import annotations

import socket

from emulator.video.server import BOUNDARY
from protocol.bearer import bus_authorization


class PartReader:
    """One raw HTTP connection to ``path``; ``receive_buffer`` shrinks the kernel buffer."""

    def __init__(
        self, port: int, path: str, receive_buffer: int | None = None, timeout: float = 5.0
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if receive_buffer:  # must precede connect() to bound the TCP window
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
        self.sock.settimeout(timeout)
        self.sock.connect(("127.0.0.1", port))
        # The emulator's camera process asks for the bus token.
        auth = "".join(f"{k}: {v}\r\n" for k, v in bus_authorization().items())
        self.sock.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}\r\n".encode())
        self.file = self.sock.makefile("rb")
        status_line = self.file.readline().decode("latin-1")
        self.status = int(status_line.split()[1])
        self.headers = self._headers()

    def _headers(self) -> dict[str, str]:
        headers = {}
        while (line := self.file.readline()) not in (b"\r\n", b""):
            key, _, value = line.decode("latin-1").partition(":")
            headers[key.strip().lower()] = value.strip()
        return headers

    def body(self) -> bytes:
        """The rest of a non-streaming response."""
        return self.file.read(int(self.headers["content-length"]))

    def next_part(self) -> tuple[dict[str, str], bytes]:
        delimiter = self.file.readline()
        assert delimiter == f"--{BOUNDARY}\r\n".encode(), delimiter[:80]
        headers = self._headers()
        body = self.file.read(int(headers["content-length"]))
        assert self.file.read(2) == b"\r\n", "part body must end with CRLF"
        return headers, body

    def close(self, reset: bool = False) -> None:
        if reset:  # vanish the rude way: RST instead of FIN
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00" * 2)
        self.file.close()
        self.sock.close()
