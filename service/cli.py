"""``grasp-service`` (also ``python -m service``): run the grasp service until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import faulthandler
import json
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from quadgrasp_client.console import quiet_when_stdout_closes
from quadgrasp_client.errors import QuadgraspError

from service.config import ServiceConfig
from service.errors import ConfigError
from service.server import GraspService

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s %(message)s"
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface (every option overrides the TOML file)."""
    p = argparse.ArgumentParser(prog="grasp-service", description=__doc__)
    p.add_argument("--config", type=Path, help="TOML file ([zenoh] and [service] tables)")
    p.add_argument("--mode", choices=["peer", "client"], help="zenoh mode (default peer)")
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="listen endpoint, repeatable (default tcp/127.0.0.1:7447)",
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="connect endpoint (a router or peer), repeatable",
    )
    p.add_argument("--cell", help="cell name (default cell0)")
    p.add_argument("--prefix", help="key prefix (default quadgrasp)")
    p.add_argument("--service-id", help="this instance's id (default svc-<host>-<pid>)")
    p.add_argument("--workers", type=int, help="planning threads (default 2)")
    p.add_argument(
        "--processes", type=int, help="planner processes (default 0: plan in the worker threads)"
    )
    p.add_argument("--queue-depth", type=int, help="queued queries before 'busy' (default 16)")
    p.add_argument("--frames-per-camera", type=int, help="frames kept per camera (default 8)")
    p.add_argument("--rrd", help="record every plan to this Rerun file (.rrd)")
    p.add_argument(
        "--rerun-connect",
        metavar="URL",
        help="stream every plan to a live Rerun viewer (rerun+http://HOST:PORT/proxy)",
    )
    p.add_argument("--mcap", help="record every plan to this MCAP file")
    p.add_argument(
        "--record-keep-files",
        type=int,
        metavar="N",
        help="keep, besides the file being written, each recording's newest N finished "
        "rotated files, deleting older ones (default 0: keep every file)",
    )
    p.add_argument(
        "--check-config",
        nargs="?",
        const=True,
        default=False,
        metavar="FILE",
        help="validate the configuration (--config, or this FILE), print it as JSON and exit",
    )
    p.add_argument(
        "--log-level",
        default="INFO",
        type=str.upper,
        choices=LOG_LEVELS,
        help="logging level (default INFO)",
    )
    return p


def load_config(args: argparse.Namespace) -> ServiceConfig:
    """The configuration from the file and the options."""
    return ServiceConfig.load(
        args.config,
        mode=args.mode,
        listen=args.listen,
        connect=args.connect,
        cell=args.cell,
        prefix=args.prefix,
        service_id=args.service_id,
        workers=args.workers,
        queue_depth=args.queue_depth,
        processes=args.processes,
        frames_per_camera=args.frames_per_camera,
        rrd=args.rrd,
        rerun_connect=args.rerun_connect,
        mcap=args.mcap,
        record_keep_files=args.record_keep_files,
    )


@quiet_when_stdout_closes
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: 0 after a clean shutdown, 2 on a configuration error, 1 when the service
    cannot start (its Zenoh session does not open, a recording file cannot be made)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if isinstance(args.check_config, str):
        if args.config is not None and args.config != Path(args.check_config):
            parser.error("--check-config FILE and --config name two different files")
        args.config = Path(args.check_config)
    logging.basicConfig(level=args.log_level, format=LOG_FORMAT, stream=sys.stderr)
    try:
        config = load_config(args)
    except ConfigError as exc:
        print(f"grasp-service: {exc}", file=sys.stderr)
        return 2
    if args.check_config:
        print(json.dumps(config.to_dict(), indent=2))
        return 0
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        logging.getLogger("service").info("signal=%s stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    # `kill -USR1 PID` prints every thread's stack to stderr: for a service that seems stuck
    # (it works even when a thread holds the GIL, from the C signal handler).
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    service = GraspService(config)
    try:
        service.start()
    except (QuadgraspError, OSError) as exc:
        print(f"grasp-service: cannot start: {exc}", file=sys.stderr)
        return 1
    try:
        wait_for_stop(stop)
    finally:
        service.stop()
    return 0


def wait_for_stop(stop: threading.Event, *, poll_s: float = 0.25) -> None:
    """Return once ``stop`` is set, running the signal handlers that set it.

    Never one wait without a timeout: the kernel may hand SIGINT/SIGTERM to any thread of the
    process (Zenoh's included). Python's C-level handler then runs there and only marks the
    signal pending for the main thread; a main thread asleep on a lock with no timeout does
    not look again, and the service would ignore the signal until SIGKILL (seen in CI, and in
    4 of 1,300 stops under load). Waking every ``poll_s`` runs the pending handler in time.
    """
    while not stop.wait(poll_s):
        pass


if __name__ == "__main__":
    raise SystemExit(main())
