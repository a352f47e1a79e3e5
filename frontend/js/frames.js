// Binary camera frames from the WebSocket (docs/api.md, "Camera frames") and their
// decoding. Only the newest frame per camera matters to an operator: while one decode is
// in flight, a newer frame replaces the pending one instead of queueing behind it, so a
// slow machine shows fewer frames, never older ones.

export const HEADER_BYTES = 28;
const MAGIC = "UW3F";
const VERSION = 1;
const CAMERA_NAMES = ["left", "right"];

// All integers big-endian (DataView's default when littleEndian is false).
export function parseFrame(buffer) {
  if (!(buffer instanceof ArrayBuffer) || buffer.byteLength <= HEADER_BYTES) return null;
  const view = new DataView(buffer);
  const magic = String.fromCharCode(...new Uint8Array(buffer, 0, 4));
  if (magic !== MAGIC || view.getUint8(4) !== VERSION) return null;
  const camera = CAMERA_NAMES[view.getUint8(5)];
  if (!camera) return null;
  return {
    camera,
    sequence: view.getUint32(8, false),
    captureTime: view.getFloat64(12, false), // epoch s, the camera's X-Timestamp
    relayTime: view.getFloat64(20, false), // epoch s, when the backend sent it
    jpeg: new Uint8Array(buffer, HEADER_BYTES),
  };
}

export class LatestDecoder {
  constructor(onDecoded) {
    this.onDecoded = onDecoded; // (frame, ImageBitmap) => void; it owns the bitmap
    this.busy = { left: false, right: false };
    this.pending = { left: null, right: null };
    this.failures = 0;
  }

  push(frame) {
    if (this.busy[frame.camera]) {
      this.pending[frame.camera] = frame; // replaces, never queues
    } else {
      this.decode(frame);
    }
  }

  async decode(frame) {
    const camera = frame.camera;
    this.busy[camera] = true;
    try {
      const bitmap = await createImageBitmap(new Blob([frame.jpeg], { type: "image/jpeg" }));
      this.onDecoded(frame, bitmap);
    } catch (err) {
      // A corrupt JPEG costs one frame; say so once, not twenty times a second.
      if (this.failures++ === 0) console.warn(`a ${camera} camera frame did not decode:`, err);
    } finally {
      this.busy[camera] = false;
      const next = this.pending[camera];
      if (next) {
        this.pending[camera] = null;
        this.decode(next);
      }
    }
  }
}
