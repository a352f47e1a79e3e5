"""`uw3hil emulator`: run the emulated UW3 controller on a CAN bus until stopped."""

from __future__ import annotations

import argparse
import logging
import sys

from protocol import bus_token
from protocol.cameras import Cameras
from protocol.cli_args import add_bus_arguments, add_config_argument, bus_from_args, describe_bus
from protocol.config import load_section
from protocol.signals import StopSignals
from protocol.timing import freeze_startup_objects, go_realtime

from .cameras import ScenePublisher, renderer_config
from .config import EmulatorConfig
from .faults import KINDS, FaultSpec
from .harness import HarnessServer
from .node import EmulatorNode
from .video.process import CameraProcess
from .world.validate import validate_scene

log = logging.getLogger("uw3hil.emulator")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    add_config_argument(parser)
    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a fault, KIND[=VALUE][@START][+DURATION]; KIND: " + ", ".join(KINDS),
    )
    parser.add_argument("--seed", type=int, help="seed the resolver noise (reproducible runs)")
    parser.add_argument("--no-video", action="store_true", help="do not render the cameras")
    parser.add_argument("--video-port", type=int, help="port of the camera streams (0 = free)")
    parser.add_argument("--harness-port", type=int, help="port of the test harness (0 = free)")


def load_config(args: argparse.Namespace) -> EmulatorConfig:
    config = load_section("emulator", EmulatorConfig, args.config)
    updates = {}
    if args.fault:
        for spec in args.fault:
            FaultSpec.parse(spec)  # refuse a bad spec before anything starts
        updates["faults"] = [*config.faults, *args.fault]
    if args.seed is not None:
        updates["resolver"] = config.resolver.model_copy(update={"seed": args.seed})
    video = {}
    if args.no_video:
        video["enabled"] = False
    if args.video_port is not None:
        video["port"] = args.video_port
    if video:
        updates["video"] = config.video.model_copy(update=video)
    if args.harness_port is not None:
        updates["harness"] = config.harness.model_copy(update={"port": args.harness_port})
    return config.model_copy(update=updates)


def start_cameras(node: EmulatorNode, config: EmulatorConfig, cameras: Cameras):
    """The camera process and the thread that feeds it the true state."""
    video = config.video
    process = CameraProcess().start(
        "emulator.cameras:make_renderers",
        renderer_config(config.scene, cameras, config.look),
        fps=video.fps,
        jpeg_quality=video.jpeg_quality,
        host=video.host,
        port=video.port,
    )
    publisher = ScenePublisher(node, process.publish, rate_hz=2 * video.fps)
    publisher.start()
    log.info("camera streams: %s  %s", process.url("left", "mjpg"), process.url("right", "mjpg"))
    return process, publisher


def run(args: argparse.Namespace) -> int:
    config = load_config(args)
    cameras = load_section("cameras", Cameras, args.config)
    validate_scene(config.scene, cameras)  # refuse a scene the cameras cannot show
    # The whole process, before any thread starts (they inherit it): a thread at normal
    # priority that holds the GIL while a busy machine keeps it off the CPU would hold
    # the real-time control loop back with it.
    go_realtime(config.realtime_priority, "the emulator")
    bus = bus_from_args(args)
    stopped = StopSignals()
    # The receive thread must hand the GIL to the control loop promptly (a physics step).
    sys.setswitchinterval(min(sys.getswitchinterval(), 1.0 / config.internal_rate_hz))
    try:
        node = EmulatorNode(bus, config)  # it owns the bus from here
    except BaseException:
        bus.shutdown()
        raise
    with node:
        harness = camera_process = publisher = None
        if config.harness.enabled:
            token = bus_token.ensure_token()
            harness = HarnessServer(node, token, config.harness.host, config.harness.port)
            harness.start()
            log.warning(
                "test harness on %s: FOR TESTS ONLY (it moves objects and injects faults;"
                " changes need the bus token); never expose this port",
                harness.url,
            )
        if config.video.enabled:
            camera_process, publisher = start_cameras(node, config, cameras)
        freeze_startup_objects()
        node.start()
        log.info(
            "UW3 emulator running on %s (%.0f Hz physics, %.0f Hz feedback, %s loop)",
            describe_bus(args),
            config.internal_rate_hz,
            config.feedback_rate_hz,
            config.loop,
        )
        while not stopped.wait(0.5):
            if camera_process is not None and not camera_process.alive:
                log.error("the camera process died; stopping the emulator")
                break
        node.stop()
        for part in (publisher, camera_process, harness):
            if part is not None:
                part.stop()
    return 0
