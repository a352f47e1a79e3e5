"""The operator station's HTTP and WebSocket API (docs/api.md)."""
