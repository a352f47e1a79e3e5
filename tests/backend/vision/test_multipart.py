"""The multipart splitter, fed the same stream in arbitrary pieces."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.vision.multipart import ChunkedDecoder, MultipartParser, StreamError, boundary_of

BOUNDARY = "uw3frame"
# Bodies may contain anything, even a delimiter, when the part states its length.
bodies = st.lists(
    st.binary(max_size=300) | st.just(b"\r\n--uw3frame\r\n") | st.just(b"\xff\xd8--uw3"),
    min_size=1,
    max_size=6,
)


def stream_of(parts: list[bytes], *, lengths: bool, newline: bytes = b"\r\n") -> bytes:
    out = b"preamble the parser must skip" + newline
    for i, body in enumerate(parts):
        head = [b"Content-Type: image/jpeg", f"X-Sequence: {i + 1}".encode()]
        if lengths:
            head.append(f"Content-Length: {len(body)}".encode())
        out += b"--" + BOUNDARY.encode() + newline
        out += newline.join(head) + newline + newline + body + newline
    return out + b"--" + BOUNDARY.encode() + newline  # the delimiter that ends the last


def split(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    return [data[a:b] for a, b in zip([0, *points], [*points, len(data)], strict=True)]


def feed_all(parser: MultipartParser, pieces: list[bytes]) -> list[tuple[dict, bytes]]:
    return [part for piece in pieces for part in parser.feed(piece)]


@settings(max_examples=150, deadline=None)
@given(parts=bodies, cuts=st.lists(st.integers(min_value=0), max_size=40))
def test_parts_with_content_length_survive_any_chunking(parts: list[bytes], cuts) -> None:
    got = feed_all(MultipartParser(BOUNDARY), split(stream_of(parts, lengths=True), cuts))
    assert [body for _, body in got] == parts
    assert [h["x-sequence"] for h, _ in got] == [str(i + 1) for i in range(len(parts))]


# Without a length, a body cannot contain the delimiter; with bare-LF framing it cannot
# end in CR either (that CR would read as half of a CRLF line break).
plain_bodies = st.lists(
    st.binary(max_size=300).filter(lambda b: b"--uw3frame" not in b and not b.endswith(b"\r")),
    min_size=1,
    max_size=6,
)


@settings(max_examples=150, deadline=None)
@given(
    parts=plain_bodies,
    cuts=st.lists(st.integers(min_value=0), max_size=40),
    newline=st.sampled_from([b"\r\n", b"\n"]),
)
def test_parts_without_length_end_at_the_delimiter(parts, cuts, newline: bytes) -> None:
    data = stream_of(parts, lengths=False, newline=newline)
    got = feed_all(MultipartParser(BOUNDARY), split(data, cuts))
    assert [body for _, body in got] == parts


def test_one_byte_at_a_time() -> None:
    parts = [b"\xff\xd8abc\xff\xd9", b"", b"\r\n\r\n"]
    data = stream_of(parts, lengths=True)
    got = feed_all(MultipartParser(BOUNDARY), [data[i : i + 1] for i in range(len(data))])
    assert [body for _, body in got] == parts


@pytest.mark.parametrize("line", [b"----cam", b"--cam"])  # RFC form, and used verbatim
def test_a_boundary_that_already_starts_with_dashes(line: bytes) -> None:
    data = line + b"\r\n\r\nabc\r\n" + line + b"\r\nX: 1\r\n\r\nde\r\n" + line + b"\r\n"
    assert [b for _, b in MultipartParser("--cam").feed(data)] == [b"abc", b"de"]


def test_a_part_that_never_ends_is_an_error() -> None:
    parser = MultipartParser(BOUNDARY, max_part_bytes=1000)
    parser.feed(b"--uw3frame\r\nContent-Type: image/jpeg\r\n\r\n")
    with pytest.raises(StreamError, match="exceeds 1000 bytes"):
        parser.feed(b"x" * 2000)


@pytest.mark.parametrize(
    "header, boundary",
    [
        ("multipart/x-mixed-replace; boundary=uw3frame", "uw3frame"),
        ('multipart/x-mixed-replace;boundary="my boundary"', "my boundary"),
        ("Multipart/X-Mixed-Replace; Boundary=--myboundary", "--myboundary"),
    ],
)
def test_boundary_of(header: str, boundary: str) -> None:
    assert boundary_of(header) == boundary


@pytest.mark.parametrize("header", [None, "image/jpeg", "multipart/x-mixed-replace"])
def test_boundary_of_refuses_what_is_not_mjpeg(header: str | None) -> None:
    with pytest.raises(StreamError):
        boundary_of(header)


@settings(max_examples=200, deadline=None)
@given(
    payload=st.binary(max_size=2000),
    chunk_sizes=st.lists(st.integers(1, 500), min_size=1, max_size=10),
    cuts=st.lists(st.integers(0, 3000), max_size=12),
)
def test_chunked_coding_is_removed_whatever_the_pieces(payload, chunk_sizes, cuts) -> None:
    body, at, sizes = b"", 0, iter(chunk_sizes * (len(payload) + 1))
    while at < len(payload):  # the payload cut into chunks, some with an extension
        size = next(sizes)
        piece = payload[at : at + size]
        extension = b";name=value" if size % 3 == 0 else b""
        body += f"{len(piece):x}".encode() + extension + b"\r\n" + piece + b"\r\n"
        at += size
    body += b"0\r\nX-Trailer: yes\r\n\r\n"
    decoder, out, start = ChunkedDecoder(), b"", 0
    for cut in [*sorted(c for c in cuts if c <= len(body)), len(body)]:
        out += decoder.feed(body[start:cut])
        start = cut
    assert out == payload and decoder.done


@pytest.mark.parametrize(
    "body", [b"zz\r\nabc\r\n", b"3\r\nabcd\r\n", b"3" * 2000], ids=["size", "long", "line"]
)
def test_broken_chunked_coding_is_a_stream_error(body) -> None:
    with pytest.raises(StreamError):
        ChunkedDecoder().feed(body)
