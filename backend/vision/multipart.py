"""Splitting a ``multipart/x-mixed-replace`` byte stream (MJPEG) into its parts, fed in
arbitrary pieces: what `backend.vision.stream.CameraStream` reads a camera with."""

from __future__ import annotations

from email.message import Message


class StreamError(Exception):
    """The camera answered with something that is not a usable MJPEG stream."""


def boundary_of(content_type: str | None) -> str:
    """The multipart boundary named by a ``Content-Type`` header (quotes removed)."""
    message = Message()
    message["Content-Type"] = content_type or ""
    if message.get_content_maintype() != "multipart":
        raise StreamError(f"not an MJPEG stream: Content-Type {content_type!r}")
    boundary = message.get_param("boundary")
    if not isinstance(boundary, str) or not boundary:
        raise StreamError(f"multipart stream without a boundary: {content_type!r}")
    return boundary


class MultipartParser:
    """Splits a multipart byte stream fed in arbitrary pieces into (headers, body) parts.

    With ``Content-Length`` the body is read by count (a JPEG may contain any bytes);
    without it the body ends at the next line break + delimiter. Header names are lower-cased.
    Some cameras put the leading ``--`` into the boundary parameter itself; a delimiter
    line is recognised either way.
    """

    def __init__(self, boundary: str, max_part_bytes: int = 16 * 1024 * 1024) -> None:
        token = boundary.encode("latin-1")
        # RFC 2046 delimiter first; the camera quirk (boundary used verbatim) second.
        self._delimiters = [b"--" + token] + ([token] if token.startswith(b"--") else [])
        self._keep = len(self._delimiters[0]) + 1  # longest marker: LF + delimiter
        self._max = max_part_bytes
        self._buffer = bytearray()
        self._state = "seek"
        self._headers: dict[str, str] = {}
        self._need = 0
        self._scanned = 0  # body bytes already searched for the delimiter

    def feed(self, data: bytes) -> list[tuple[dict[str, str], bytes]]:
        self._buffer += data
        parts = []
        while True:
            part = self._step()
            if part is None:
                break
            if part is not _CONTINUE:
                parts.append(part)
        if len(self._buffer) > self._max:
            raise StreamError(f"multipart part exceeds {self._max} bytes without ending")
        return parts

    def _step(self) -> tuple[dict[str, str], bytes] | object | None:
        buf = self._buffer
        if self._state == "seek":
            at = _find_first(buf, self._delimiters, 0)
            if at < 0:  # keep a tail that may be the start of a split delimiter
                del buf[: max(0, len(buf) - self._keep)]
                return None
            eol = buf.find(b"\n", at)
            if eol < 0:
                return None
            del buf[: eol + 1]
            self._state = "headers"
            return _CONTINUE
        if self._state == "headers":
            end, size = _blank_line(buf)
            if end < 0:
                return None
            self._headers = parse_headers(bytes(buf[:end]))
            del buf[: end + size]
            length = self._headers.get("content-length", "").strip()
            self._need = int(length) if length.isdigit() else -1
            self._state, self._scanned = "body", 0
            return _CONTINUE
        if self._need >= 0:
            if len(buf) < self._need:
                return None
            body = bytes(buf[: self._need])
            del buf[: self._need]
        else:  # the body ends at the line break before a delimiter, CRLF or bare LF
            markers = [b"\n" + d for d in self._delimiters]
            at = _find_first(buf, markers, max(0, self._scanned - self._keep))
            if at < 0:
                self._scanned = len(buf)
                return None
            body = bytes(buf[: at - 1 if at and buf[at - 1] == 13 else at])
            del buf[:at]
        self._state = "seek"
        return self._headers, body


_CONTINUE = object()


def _find_first(buf: bytearray, needles: list[bytes], start: int) -> int:
    found = [at for needle in needles if (at := buf.find(needle, start)) >= 0]
    return min(found, default=-1)


def _blank_line(buf: bytearray) -> tuple[int, int]:
    """Where the header block ends and the length of its terminator; (-1, 0) if not yet."""
    if buf.startswith(b"\r\n"):
        return 0, 2
    if buf.startswith(b"\n"):
        return 0, 1
    found = [(at, len(t)) for t in (b"\r\n\r\n", b"\n\n") if (at := buf.find(t)) >= 0]
    return min(found) if found else (-1, 0)


def parse_headers(block: bytes) -> dict[str, str]:
    headers = {}
    for line in block.decode("latin-1").splitlines():
        key, sep, value = line.partition(":")
        if sep:
            headers[key.strip().lower()] = value.strip()
    return headers


class ChunkedDecoder:
    """Removes HTTP/1.1 chunked transfer coding from a body fed in arbitrary pieces.

    Done here rather than by http.client so that a read takes whatever bytes have arrived
    and never waits inside a chunk's framing: http.client's chunked ``read1`` leaves a
    chunk's closing CRLF in the socket, so the socket looks readable while the next read
    would block until the next chunk (a camera that sends each frame as a chunk would be
    read a frame late, and the frames in between counted as skipped).
    """

    def __init__(self, max_line_bytes: int = 1024) -> None:
        self._buffer = bytearray()
        self._left = 0  # payload bytes left in the current chunk
        self._state = "size"  # size, data, crlf, trailer, done
        self._max_line = max_line_bytes

    @property
    def done(self) -> bool:
        """The last (zero-length) chunk and its trailer have been read."""
        return self._state == "done"

    def feed(self, data: bytes) -> bytes:
        self._buffer += data
        out = bytearray()
        buf = self._buffer
        while buf and self._state != "done":
            if self._state == "data":
                take = min(self._left, len(buf))
                out += buf[:take]
                del buf[:take]
                self._left -= take
                if self._left == 0:
                    self._state = "crlf"
                continue
            eol = buf.find(b"\n")
            if eol < 0:
                if len(buf) > self._max_line:
                    raise StreamError("chunked stream: a line without an end")
                break
            line = bytes(buf[:eol]).strip()
            del buf[: eol + 1]
            if self._state == "crlf":
                self._state = "size"
                if line:
                    raise StreamError("chunked stream: a chunk longer than its size")
            elif self._state == "size":
                try:
                    self._left = int(line.split(b";")[0], 16)
                except ValueError:
                    raise StreamError(f"chunked stream: bad chunk size {line[:20]!r}") from None
                self._state = "data" if self._left else "trailer"
            elif not line:  # the blank line that ends the trailer
                self._state = "done"
        return bytes(out)
