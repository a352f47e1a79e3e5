// The backend's REST API (bearer token) and its WebSocket (state, frames, fast commands),
// as described in docs/api.md. URLs are relative to the page, so the page also works
// behind a reverse proxy that serves it under a path prefix.

export class ApiError extends Error {
  constructor(status, kind, detail, body = null) {
    super(detail);
    this.status = status; // 0: no answer at all
    this.kind = kind;
    this.detail = detail;
    // The whole answer: some refusals carry more than their detail (a refused path, its
    // solids and where: "collision").
    this.body = body;
  }
}

// The contract says {"detail": str, "error": kind}; request validation may still answer
// with FastAPI's list of {loc, msg} entries, so both are made readable.
function detailText(body, fallback) {
  const detail = body?.detail;
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail
      .map((d) => {
        const where = Array.isArray(d.loc) ? d.loc.filter((p) => p !== "body").join(".") : "";
        return where ? `${where}: ${d.msg}` : d.msg ?? JSON.stringify(d);
      })
      .join("; ");
  }
  return fallback;
}

export function apiUrl(path, scheme) {
  const url = new URL(`api/v1${path}`, document.baseURI);
  if (scheme === "ws") url.protocol = url.protocol === "https:" ? "wss:" : "ws:";
  return url;
}

export function createRest({ getToken, onUnauthorized }) {
  async function request(method, path, body, { timeoutMs = 10000 } = {}) {
    const controller = new AbortController();
    const timer = setTimeout(() => controller.abort(), timeoutMs);
    const headers = { Authorization: `Bearer ${getToken()}`, Accept: "application/json" };
    if (body !== undefined) headers["Content-Type"] = "application/json";
    let res;
    let text;
    try {
      res = await fetch(apiUrl(path), {
        method,
        headers,
        body: body === undefined ? undefined : JSON.stringify(body),
        signal: controller.signal,
        cache: "no-store",
      });
      text = await res.text();
    } catch (err) {
      const why = err.name === "AbortError"
        ? `no answer from the backend within ${timeoutMs / 1000} s`
        : "the backend cannot be reached";
      throw new ApiError(0, "network", why);
    } finally {
      clearTimeout(timer);
    }
    let data = null;
    if (text) {
      try {
        data = JSON.parse(text);
      } catch {
        data = null;
      }
    }
    if (!res.ok) {
      const err = new ApiError(res.status, data?.error ?? `http_${res.status}`,
        detailText(data, `${res.status} ${res.statusText}`), data);
      if (res.status === 401) onUnauthorized(err);
      throw err;
    }
    return data;
  }
  return {
    get: (path, opts) => request("GET", path, undefined, opts),
    post: (path, body = {}, opts) => request("POST", path, body, opts),
    put: (path, body, opts) => request("PUT", path, body, opts),
    del: (path, opts) => request("DELETE", path, undefined, opts),
  };
}

const BACKOFF_MS = [500, 1000, 2000, 4000, 8000];
// State arrives at 25 Hz: this long without any message means the socket is dead even if
// the browser has not noticed yet (a pulled cable does not close a TCP connection).
const SILENCE_MS = 2500;

// One WebSocket at a time, reconnected with backoff. `open` is true only after hello:
// before it the server has not accepted the token, so nothing may rely on the socket.
export class Link {
  constructor({ getToken, onSocket, onHello, onMessage, onFrame, onDown, onRejected }) {
    Object.assign(this, { getToken, onSocket, onHello, onMessage, onFrame, onDown, onRejected });
    this.ws = null;
    this.attempt = 0;
    this.helloSeen = false;
    this.stopped = true;
    this.retryTimer = null;
    this.watchdog = null;
    this.lastRx = 0;
    this.nextId = 1;
  }

  get open() {
    return this.helloSeen && this.ws?.readyState === WebSocket.OPEN;
  }

  start() {
    this.stopped = false;
    clearTimeout(this.retryTimer);
    this.connect();
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.retryTimer);
    this.dropSocket(1000, "page closed the link");
  }

  // Returns the id it sent with, or null when the socket cannot take it.
  send(message) {
    if (!this.open) return null;
    const id = message.id ?? this.nextId++;
    try {
      this.ws.send(JSON.stringify({ ...message, id }));
      return id;
    } catch {
      return null;
    }
  }

  // "I have this frame": the backend sends this camera's next (the newest) only then, so
  // no buffer on the way fills with old frames. No id, no reply.
  ackFrame(frame) {
    if (!this.open) return;
    try {
      this.ws.send(JSON.stringify({ type: "frame_ack", camera: frame.camera, sequence: frame.sequence }));
    } catch {
      /* the socket is closing; its frames no longer matter */
    }
  }

  connect() {
    let ws;
    try {
      ws = new WebSocket(apiUrl("/ws", "ws"), ["uw3hil.v1", `bearer.${this.getToken()}`]);
    } catch (err) {
      // A token with characters a subprotocol may not carry lands here.
      this.onRejected?.(`the token cannot be sent (${err.message})`);
      return;
    }
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    this.onSocket?.(ws);
    ws.onopen = () => {
      this.lastRx = performance.now();
      clearInterval(this.watchdog);
      this.watchdog = setInterval(() => {
        if (performance.now() - this.lastRx > SILENCE_MS) this.dropSocket(4000, "silent");
      }, 500);
    };
    ws.onmessage = (event) => {
      if (this.ws !== ws) return;
      this.lastRx = performance.now();
      if (typeof event.data !== "string") {
        this.onFrame(event.data, Date.now());
        return;
      }
      let message;
      try {
        message = JSON.parse(event.data);
      } catch {
        return;
      }
      if (message.type === "hello") {
        this.helloSeen = true;
        this.attempt = 0;
        this.onHello(message);
      } else {
        this.onMessage(message);
      }
    };
    ws.onclose = (event) => this.closed(ws, event);
    ws.onerror = () => {}; // a close event follows; it carries what there is to know
  }

  dropSocket(code, reason) {
    const ws = this.ws;
    if (!ws) return;
    try {
      ws.close(code, reason);
    } catch {
      /* already closing */
    }
    this.closed(ws, { code, reason, wasClean: false, hadHello: this.helloSeen });
  }

  closed(ws, event) {
    if (this.ws !== ws) return; // an old socket's late close
    const hadHello = event.hadHello ?? this.helloSeen;
    this.ws = null;
    this.helloSeen = false;
    clearInterval(this.watchdog);
    if (this.stopped) return;
    const delay = BACKOFF_MS[Math.min(this.attempt, BACKOFF_MS.length - 1)];
    this.attempt += 1;
    // A browser cannot see the HTTP status of a refused handshake; the caller checks the
    // token over REST when the socket never got as far as hello.
    this.onDown({ attempt: this.attempt, delayMs: delay, code: event.code, hadHello });
    this.retryTimer = setTimeout(() => this.connect(), delay);
  }
}
