// Binary camera frames from the WebSocket (docs/api.md, "Camera frames") and their
// decoding. Only the newest frame per camera matters to an operator: while one decode is
// in flight, a newer frame replaces the pending one instead of queueing behind it, so a
// slow machine shows fewer frames, never older ones. A frame older than the backend's
// `video_max_frame_age_s` (hello.limits) is dropped wherever it is found: on arrival,
// after decoding and before drawing (views.js).

export const HEADER_BYTES = 28;
export const TIMED_HEADER_BYTES = 44; // version 2: + served and received times
const MAGIC = "UW3F";
const VERSIONS = { 1: HEADER_BYTES, 2: TIMED_HEADER_BYTES };
const CAMERA_NAMES = ["left", "right"];
export const DEFAULT_MAX_AGE_MS = 500;

// All integers big-endian (DataView's default when littleEndian is false). `receivedAt`
// is when the page took the message in (epoch ms, the clock of Date.now()).
export function parseFrame(buffer, receivedAt = Date.now()) {
  if (!(buffer instanceof ArrayBuffer) || buffer.byteLength <= HEADER_BYTES) return null;
  const view = new DataView(buffer);
  const magic = String.fromCharCode(...new Uint8Array(buffer, 0, 4));
  const headerBytes = VERSIONS[view.getUint8(4)];
  if (magic !== MAGIC || !headerBytes || buffer.byteLength <= headerBytes) return null;
  const camera = CAMERA_NAMES[view.getUint8(5)];
  if (!camera) return null;
  const timed = headerBytes === TIMED_HEADER_BYTES;
  return {
    camera,
    sequence: view.getUint32(8, false),
    captureTime: view.getFloat64(12, false), // epoch s, the camera's X-Timestamp
    relayTime: view.getFloat64(20, false), // epoch s, when the backend sent it
    servedTime: timed ? view.getFloat64(28, false) : NaN, // epoch s, the camera server's
    backendTime: timed ? view.getFloat64(36, false) : NaN, // epoch s, the backend's receipt
    receivedAt, // epoch ms, here
    jpeg: new Uint8Array(buffer, headerBytes),
  };
}

// Milliseconds since the frame's capture: its age when the backend relayed it (the two
// stamps of the backend's side, as its state's age_ms) plus the time since it arrived here
// (this machine's clock alone). A clock here set apart from the backend's then neither
// hides a stale frame nor makes a fresh one look old.
export function frameAgeMs(frame, now = Date.now()) {
  const atRelayMs = (frame.relayTime - frame.captureTime) * 1000;
  if (!Number.isFinite(atRelayMs) || !Number.isFinite(frame.receivedAt)) return now - frame.captureTime * 1000;
  return atRelayMs + (now - frame.receivedAt);
}

export class LatestDecoder {
  constructor(onDecoded, { maxAgeMs = () => DEFAULT_MAX_AGE_MS, onStale = () => {} } = {}) {
    this.onDecoded = onDecoded; // (frame, ImageBitmap) => void; it owns the bitmap
    this.maxAgeMs = maxAgeMs;
    this.onStale = onStale; // (frame, where) => void
    this.busy = { left: false, right: false };
    this.pending = { left: null, right: null };
    this.failures = 0;
    this.superseded = 0; // frames replaced by a newer one before their decode began
  }

  push(frame) {
    if (frameAgeMs(frame) > this.maxAgeMs()) {
      this.onStale(frame, "arrival");
    } else if (this.busy[frame.camera]) {
      if (this.pending[frame.camera]) this.superseded += 1;
      this.pending[frame.camera] = frame; // replaces, never queues
    } else {
      this.decode(frame);
    }
  }

  async decode(frame) {
    const camera = frame.camera;
    this.busy[camera] = true;
    try {
      // Off the main thread: the browser decodes the JPEG while the page goes on.
      const bitmap = await createImageBitmap(new Blob([frame.jpeg], { type: "image/jpeg" }));
      frame.decodedAt = Date.now();
      if (frameAgeMs(frame) > this.maxAgeMs()) {
        bitmap.close();
        this.onStale(frame, "decoded");
      } else {
        this.onDecoded(frame, bitmap);
      }
    } catch (err) {
      // A corrupt JPEG costs one frame; say so once, not twenty times a second.
      if (this.failures++ === 0) console.warn(`a ${camera} camera frame did not decode:`, err);
    } finally {
      this.busy[camera] = false;
      const next = this.pending[camera];
      if (next) {
        this.pending[camera] = null;
        this.push(next); // its age is checked again: it may have waited
      }
    }
  }
}
