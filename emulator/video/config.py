"""The camera streams' section of the rig configuration."""

from __future__ import annotations

from pydantic import Field

from protocol.config import Section


class VideoConfig(Section):
    """How the emulator renders and serves its cameras (MJPEG over HTTP)."""

    enabled: bool = Field(True, description="render and serve the cameras at all")
    fps: float = Field(20.0, ge=1.0, le=60.0, description="frames rendered per camera, 1/s")
    jpeg_quality: int = Field(80, ge=30, le=100, description="JPEG quality of every frame, %")
    host: str = Field(
        "127.0.0.1", description="address the streams bind; loopback, they are unauthenticated"
    )
    port: int = Field(8090, ge=0, le=65535, description="TCP port of the streams; 0 = any free")
