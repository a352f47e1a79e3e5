"""Camera sources served on loopback by Debian's ffmpeg, for the source tests and
`uw3hil bench`: a 640x480 test card at 20 frames/s as MJPEG over HTTP (ffmpeg's own
one-client HTTP server), as H.264 over RTP/UDP with its SDP file, and as H.264 over RTSP
(a small RTSP server here that answers DESCRIBE with ffmpeg's SDP and relays its RTP
packets over the RTSP connection, interleaved, as OpenCV asks for). Each ffmpeg is ended
by its pid."""

from __future__ import annotations

import contextlib
import re
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

FPS = 20
SIZE = (640, 480)
TEST_CARD = ["-re", "-f", "lavfi", "-i", f"testsrc=size={SIZE[0]}x{SIZE[1]}:rate={FPS}"]
H264 = ["-c:v", "libx264", "-preset", "ultrafast", "-tune", "zerolatency", "-g", str(FPS // 2)]
# The parameter sets in the SDP (global header) and with every key frame too (dump_extra),
# so that a reader that joins late starts at the next key frame.
H264 += ["-pix_fmt", "yuv420p", "-flags", "+global_header", "-bsf:v", "dump_extra"]
START_TIMEOUT_S = 10.0


NO_FFMPEG = (
    "Debian's ffmpeg is not installed: `./uw3hil test` installs it as root with apt-get, "
    "or run apt-get install ffmpeg"
)


def ffmpeg_executable() -> str:
    """Debian's ffmpeg; `FileNotFoundError` (saying how to install it) without it."""
    found = shutil.which("ffmpeg")
    if found is None:
        raise FileNotFoundError(NO_FFMPEG)
    return found


def free_tcp_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def free_rtp_port() -> int:
    """An even UDP port whose successor (RTCP) is free too."""
    for _ in range(100):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rtp:
            rtp.bind(("127.0.0.1", 0))
            port = rtp.getsockname()[1]
            if port % 2 or port > 65534:
                continue
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rtcp:
                try:
                    rtcp.bind(("127.0.0.1", port + 1))
                except OSError:
                    continue
            return port
    raise RuntimeError("no free pair of UDP ports on loopback")


class FFmpeg:
    """One ffmpeg process, started with ``args`` (after the test card); `stop` ends it by
    its pid. A context manager."""

    def __init__(self, args: list[str], log: Path) -> None:
        self.args, self.log = args, log
        self.process: subprocess.Popen | None = None

    def start(self) -> FFmpeg:
        command = [ffmpeg_executable(), "-hide_banner", "-nostdin", "-loglevel", "warning"]
        with open(self.log, "ab") as out:
            self.process = subprocess.Popen(
                command + TEST_CARD + self.args, stdout=out, stderr=out, stdin=subprocess.DEVNULL
            )
        return self

    def stop(self) -> None:
        process, self.process = self.process, None
        if process is None or process.poll() is not None:
            return
        process.terminate()
        try:
            process.wait(5.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5.0)

    def __enter__(self) -> FFmpeg:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def mjpeg_over_http(port: int, log: Path) -> FFmpeg:
    """MJPEG parts (no X- headers) at http://127.0.0.1:port/cam.mjpg, for one client."""
    mjpeg = ["-c:v", "mjpeg", "-q:v", "5", "-f", "mpjpeg", "-listen", "1"]
    kind = ["-content_type", "multipart/x-mixed-replace;boundary=ffmpeg"]
    return FFmpeg([*mjpeg, *kind, f"http://127.0.0.1:{port}/cam.mjpg"], log)


def h264_over_rtp(port: int, sdp: Path, log: Path) -> FFmpeg:
    """H.264 RTP packets to udp 127.0.0.1:port, described in ``sdp`` (written at start)."""
    return FFmpeg([*H264, "-f", "rtp", "-sdp_file", str(sdp), f"rtp://127.0.0.1:{port}"], log)


def wait_for_sdp(path: Path, timeout: float = START_TIMEOUT_S) -> str:
    """The SDP file ffmpeg writes once it starts sending (its text)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError):
            text = path.read_text()
            if "a=rtpmap" in text:
                return text
        time.sleep(0.02)
    raise TimeoutError(f"ffmpeg wrote no SDP file at {path}")


class RtspRelay:
    """A one-stream RTSP server on 127.0.0.1 for tests: DESCRIBE answers with the SDP of an
    H.264 RTP stream that ffmpeg sends to this server's UDP port; SETUP takes TCP
    interleaved transport only (what OpenCV asks for); after PLAY each RTP packet is
    relayed to every playing client as an interleaved frame on channel 0."""

    def __init__(self) -> None:
        self.rtsp = socket.create_server(("127.0.0.1", 0))
        self.port = self.rtsp.getsockname()[1]
        self.udp_port = free_rtp_port()
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", self.udp_port))
        self.udp.settimeout(0.2)
        self.sdp = ""
        self.players: list[socket.socket] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._accept, daemon=True),
            threading.Thread(target=self._relay, daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    @property
    def url(self) -> str:
        return f"rtsp://127.0.0.1:{self.port}/cam"

    def describe(self, sdp: str) -> None:
        """The stream's SDP as ffmpeg wrote it; each client is sent it with a control URL."""
        media = re.sub(r"^m=video \d+", "m=video 0", sdp, flags=re.M)
        media = re.sub(r"^c=IN IP4 .*$", "c=IN IP4 0.0.0.0", media, flags=re.M)
        self.sdp = media.rstrip("\r\n").replace("\r\n", "\n").replace("\n", "\r\n")
        self.sdp += "\r\na=control:track0\r\n"

    def drop_players(self) -> None:
        """Hang up on every client (a camera that goes away)."""
        with self._lock:
            players, self.players = self.players, []
        for player in players:
            with contextlib.suppress(OSError):
                player.shutdown(socket.SHUT_RDWR)
            player.close()

    def close(self) -> None:
        self._stop.set()
        self.drop_players()
        self.rtsp.close()
        self.udp.close()
        for thread in self._threads:
            thread.join(2.0)

    def _accept(self) -> None:
        self.rtsp.settimeout(0.2)
        while not self._stop.is_set():
            try:
                conn, _ = self.rtsp.accept()
            except (TimeoutError, OSError):
                continue
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        data = b""
        with contextlib.suppress(OSError):
            while not self._stop.is_set():
                while b"\r\n\r\n" not in data:
                    chunk = conn.recv(4096)
                    if not chunk:
                        return
                    data += chunk
                head, _, data = data.partition(b"\r\n\r\n")
                lines = head.decode("latin-1").split("\r\n")
                method = lines[0].split(" ")[0]
                headers = {
                    k.strip().lower(): v.strip()
                    for k, _, v in (line.partition(":") for line in lines[1:])
                }
                if not self._answer(conn, method, headers):
                    return

    def _answer(self, conn: socket.socket, method: str, headers: dict[str, str]) -> bool:
        cseq = headers.get("cseq", "0")
        extra, body = "", ""
        if method == "OPTIONS":
            extra = "Public: OPTIONS, DESCRIBE, SETUP, PLAY, TEARDOWN\r\n"
        elif method == "DESCRIBE":
            body = self.sdp
            extra = f"Content-Base: {self.url}/\r\nContent-Type: application/sdp\r\n"
        elif method == "SETUP":
            if "interleaved" not in headers.get("transport", ""):
                conn.sendall(f"RTSP/1.0 461 Unsupported Transport\r\nCSeq: {cseq}\r\n\r\n".encode())
                return True
            extra = "Transport: RTP/AVP/TCP;unicast;interleaved=0-1\r\nSession: 1\r\n"
        elif method == "PLAY":
            extra = "Session: 1\r\n"
        elif method != "TEARDOWN":
            conn.sendall(f"RTSP/1.0 405 Method Not Allowed\r\nCSeq: {cseq}\r\n\r\n".encode())
            return True
        length = f"Content-Length: {len(body)}\r\n" if body else ""
        reply = f"RTSP/1.0 200 OK\r\nCSeq: {cseq}\r\n{extra}{length}\r\n{body}"
        with self._lock:  # no RTP frame in the middle of an answer
            conn.sendall(reply.encode("latin-1"))
            if method == "PLAY":
                self.players.append(conn)
        return method != "TEARDOWN"

    def _relay(self) -> None:
        while not self._stop.is_set():
            try:
                packet = self.udp.recv(65536)
            except (TimeoutError, OSError):
                continue
            frame = b"$\x00" + len(packet).to_bytes(2, "big") + packet
            with self._lock:
                players = list(self.players)
                for player in players:
                    try:
                        player.sendall(frame)
                    except OSError:
                        self.players.remove(player)
