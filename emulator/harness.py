"""The emulator's test-harness endpoint: simulation truth and control for HIL scripts.

Loopback HTTP with JSON, clearly apart from anything the backend uses (the backend sees
the arm only through CAN and the camera streams, and never calls this):

  GET    /truth            true joint angles and speeds, jaw and tool, controller state,
                           the world's object poses and attachments, its contacts now
                           and how many began since the last reset (docs/emulator.md)
  GET    /clearance[?count=N]
                           the arm's N (5) nearest pairs of solids now, by their exact
                           distance (intended touching left out; a few ms a query)
  GET    /events?since=N   world events (jaw, tool, seized, released, gripped, contact
                           began / ended), from index N
  POST   /reset            put every object back where the scene starts it, and clear
                           the contact count
  POST   /place            {"object": "tool", "pose": 4x4 nested list} move an object;
                           {"object": "board", "pose": 4x4 | null, "frame": "base" | "tcp"}
                           puts the calibration board there (in the jaw: "tcp"), or away
  GET    /faults           active fault specs
  POST   /faults           {"spec": "stuck=3@0+2"} inject a fault
  DELETE /faults[?kind=K]  clear all faults, or those of one kind

Errors are JSON too: {"error": "..."} with 400 (bad request), 404, 409 (refused).

Reading is open (on loopback). Every request that changes the simulation needs
``Authorization: Bearer <token>`` (the rig's bus token: whoever has it can move the arm
anyway) and a JSON body (``Content-Type: application/json``), so that no web page can
post a fault to it with a cross-site form. It is for tests only: never expose its port.
"""

from __future__ import annotations

import json
import logging
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, urlparse

import numpy as np

from protocol.bearer import bearer_matches

from .faults import FaultSpec

log = logging.getLogger(__name__)
MAX_BODY = 64 * 1024
DEFAULT_NEAREST = 5
MAX_NEAREST = 100


class HarnessError(Exception):
    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


class HarnessServer:
    def __init__(self, node: Any, token: str, host: str = "127.0.0.1", port: int = 0) -> None:
        self.node, self.token = node, token
        handler = type("Handler", (_Handler,), {"harness": self})
        self.httpd = ThreadingHTTPServer((host, port), handler)
        self.httpd.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}"

    def start(self) -> None:
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()

    # -- the routes -----------------------------------------------------------------------
    def route(self, method: str, path: str, query: dict, body: Any) -> Any:
        node = self.node
        if (method, path) == ("GET", "/truth"):
            return node.truth()
        if (method, path) == ("GET", "/clearance"):
            return node.clearance(_count(query))
        if (method, path) == ("GET", "/events"):
            since = int(query.get("since", ["0"])[0])
            return node.world_events(since)
        if (method, path) == ("POST", "/reset"):
            node.reset_scene()
            return {"reset": True}
        if (method, path) == ("POST", "/place"):
            return self._place(body)
        if path == "/faults":
            return self._faults(method, query, body)
        raise HarnessError(404, f"no route {method} {path}; see the module docs for the routes")

    def _place(self, body: Any) -> dict:
        if not isinstance(body, dict) or "object" not in body or "pose" not in body:
            raise HarnessError(400, 'expected {"object": NAME, "pose": 4x4 nested list}')
        pose = None
        if body["pose"] is not None or body["object"] != "board":
            pose = np.asarray(body["pose"], dtype=float)
            if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
                raise HarnessError(400, "pose must be a finite 4x4 homogeneous matrix")
        try:
            self.node.place(str(body["object"]), pose, str(body.get("frame", "base")))
        except (KeyError, ValueError) as exc:
            raise HarnessError(409, str(exc)) from None
        return {"placed": body["object"]}

    def _faults(self, method: str, query: dict, body: Any) -> Any:
        faults = self.node.faults
        if method == "GET":
            return [_spec_json(s) for s in faults.specs]
        if method == "POST":
            if not isinstance(body, dict) or not isinstance(body.get("spec"), str):
                raise HarnessError(400, 'expected {"spec": "KIND[=VALUE][@START][+DURATION]"}')
            try:
                spec = FaultSpec.parse(body["spec"])
            except ValueError as exc:
                raise HarnessError(400, str(exc)) from None
            with self.node.lock:
                faults.inject(spec)
            return _spec_json(spec)
        if method == "DELETE":
            kind = query.get("kind", [None])[0]
            with self.node.lock:
                faults.clear(kind)
            return {"cleared": kind or "all"}
        raise HarnessError(404, f"no route {method} /faults")


def _count(query: dict) -> int:
    text = query.get("count", [str(DEFAULT_NEAREST)])[0]
    if not text.isdigit() or not 1 <= int(text) <= MAX_NEAREST:
        raise HarnessError(400, f"count must be a whole number 1..{MAX_NEAREST}, got {text!r}")
    return int(text)


def _spec_json(spec: FaultSpec) -> dict:
    duration = None if spec.duration_s == float("inf") else spec.duration_s
    return {"kind": spec.kind, "value": spec.value, "start_s": spec.start_s, "duration_s": duration}


class _Handler(BaseHTTPRequestHandler):
    harness: HarnessServer
    server_version = "uw3-hil-harness"

    def log_message(self, format: str, *args: Any) -> None:  # quiet: the rig logs enough
        log.debug("harness: " + format, *args)

    def _handle(self, method: str) -> None:
        url = urlparse(self.path)
        try:
            if method != "GET":
                self._authorize()
            body = self._body() if method in ("POST", "PUT") else None
            result = self.harness.route(method, url.path, parse_qs(url.query), body)
            self._reply(200, result)
        except HarnessError as exc:
            self._reply(exc.status, {"error": str(exc)})
        except Exception as exc:  # the harness must not take the emulator down
            log.exception("harness request failed")
            self._reply(500, {"error": f"internal error: {exc}"})

    def _authorize(self) -> None:
        if not bearer_matches(self.headers.get("Authorization"), self.harness.token):
            raise HarnessError(
                401, "changing the simulation needs Authorization: Bearer <bus token>"
            )

    def _body(self) -> Any:
        text = (self.headers.get("Content-Length") or "0").strip()
        if not text.isdigit():
            raise HarnessError(400, "Content-Length must be a non-negative integer")
        length = int(text)
        if length > MAX_BODY:
            raise HarnessError(400, f"body larger than {MAX_BODY} bytes")
        media = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if length and media != "application/json":
            raise HarnessError(415, "a body must be JSON: send Content-Type: application/json")
        raw = self.rfile.read(length) if length else b"{}"
        try:
            return json.loads(raw)
        except json.JSONDecodeError as exc:
            raise HarnessError(400, f"malformed JSON: {exc}") from None

    def _reply(self, status: int, payload: Any) -> None:
        data = json.dumps(payload).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self) -> None:
        self._handle("GET")

    def do_POST(self) -> None:
        self._handle("POST")

    def do_DELETE(self) -> None:
        self._handle("DELETE")
