"""``grasp-client``: plan, publish camera frames, or check a service's health.

    grasp-client plan --camera cam0 [--image FILE] [--frame-id N] [--top-k K]
                      [--part N | --near-px X Y | --near-mm X Y | --roi-px X Y W H |
                       --roi-mm X0 Y0 X1 Y1] [--gripper NAME=VALUE ...] [--json]
    grasp-client publish DIR_OR_FILE --camera cam0 [--fps 10] [--loop] [--count N]
    grasp-client health [--service-id ID]

Common options: ``--cell cell0 --prefix quadgrasp --connect tcp/127.0.0.1:7447 --mode client
--timeout 5`` (seconds > 0: bounds opening the session, waiting for a service and each
reply); for a secured cell (docs/security.md) ``--connect tls/HOST:PORT --tls-root-ca
CA.pem [--tls-cert CERT.pem --tls-key KEY.pem] [--user NAME --password-file FILE]``.
Exit codes: 0 ok, 1 planned but no grasp, 2 bad usage or input (also a Zenoh session that
cannot open: an endpoint that cannot be reached, or a refused login), 3 service error,
4 timeout or no service, 141 when the output's reader has gone (``| head``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from quadgrasp_client.client import GraspClient
from quadgrasp_client.console import quiet_when_stdout_closes, stdout_closed
from quadgrasp_client.errors import (
    GraspTimeout,
    ProtocolError,
    QuadgraspError,
    ServiceError,
    ServiceUnavailable,
)
from quadgrasp_client.frames import encode_file
from quadgrasp_client.protocol import PartSelector, PlanRequest, check_name
from quadgrasp_client.publisher import CameraPublisher
from quadgrasp_client.results import PlanReply
from quadgrasp_client.session import (
    DEFAULT_ENDPOINT,
    MAX_TIMEOUT_S,
    Credentials,
    SessionConfigError,
    TlsClientSettings,
    check_endpoints,
    checked_timeout,
)

_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}


def _number(text: str) -> float:
    """An option's text as a float; NaN when it is none (refused by the caller's check)."""
    try:
        return float(text)
    except ValueError:
        return math.nan


def _timeout(text: str) -> float:
    """``--timeout``: seconds, a finite number > 0 (as the client takes them)."""
    value = _number(text)
    try:
        return checked_timeout("--timeout", value)
    except QuadgraspError:
        raise argparse.ArgumentTypeError(
            f"expected a finite number of seconds > 0 and at most {MAX_TIMEOUT_S:.0f}, got {text!r}"
        ) from None


def _fps(text: str) -> float:
    """``--fps``: frames a second, a finite number >= 0 (0: as fast as they can be sent)."""
    value = _number(text)
    # (A rate so low that its period is beyond any wait is refused too: sleep would overflow.)
    if not (math.isfinite(value) and (value == 0 or value >= 1.0 / MAX_TIMEOUT_S)):
        raise argparse.ArgumentTypeError(
            f"expected frames a second, a number >= 0 (0: unpaced) and a period of at most "
            f"{MAX_TIMEOUT_S:.0f} s, got {text!r}"
        )
    return value


def _count(text: str) -> int:
    """``--count``: a whole number of frames >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number of frames >= 1, got {text!r}")
    return value


def _endpoint(text: str) -> str:
    """``--connect``: an endpoint Zenoh can parse (``tcp/HOST:PORT``, ``tls/HOST:PORT``)."""
    try:
        return check_endpoints("--connect", [text])[0]
    except SessionConfigError:
        raise argparse.ArgumentTypeError(
            f"expected a zenoh endpoint PROTOCOL/ADDRESS, e.g. {DEFAULT_ENDPOINT}, got {text!r}"
        ) from None


def add_security_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of a secured cell (docs/security.md) to a command line: ``--tls-root-ca
    PEM [--tls-cert PEM --tls-key PEM] [--user NAME --password-file FILE]``. Read them back
    with :func:`security_from_args`."""
    sec = parser.add_argument_group("security (see docs/security.md)")
    sec.add_argument(
        "--tls-root-ca",
        type=Path,
        metavar="PEM",
        help="connect over TLS (tls/ endpoints), trusting this CA certificate",
    )
    sec.add_argument("--tls-cert", type=Path, metavar="PEM", help="client certificate (mTLS)")
    sec.add_argument("--tls-key", type=Path, metavar="PEM", help="its private key (mTLS)")
    sec.add_argument("--user", help="user name for Zenoh user/password authentication")
    sec.add_argument(
        "--password-file",
        type=Path,
        metavar="FILE",
        help="file whose first line is the user's password (never a password on the command line)",
    )


def security_from_args(
    parser: argparse.ArgumentParser, args: argparse.Namespace
) -> tuple[TlsClientSettings | None, Credentials | None]:
    """The TLS settings and credentials that :func:`add_security_arguments`'s options ask for.

    Usage errors (``--user`` without ``--password-file``, a client certificate without a CA)
    exit 2 through ``parser.error``; an unreadable password file raises
    :class:`~quadgrasp_client.session.SessionConfigError`.
    """
    if (args.user is None) != (args.password_file is None):
        parser.error("--user and --password-file go together")
    if args.tls_root_ca is None and (args.tls_cert is not None or args.tls_key is not None):
        parser.error("--tls-cert and --tls-key need --tls-root-ca")
    tls = None
    if args.tls_root_ca is not None:
        tls = TlsClientSettings(args.tls_root_ca, args.tls_cert, args.tls_key)
    creds = None if args.user is None else Credentials.from_file(args.user, args.password_file)
    return tls, creds


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--cell", default="cell0")
    common.add_argument("--prefix", default="quadgrasp")
    common.add_argument(
        "--connect",
        action="append",
        type=_endpoint,
        metavar="ENDPOINT",
        help=f"zenoh endpoint, repeatable (default {DEFAULT_ENDPOINT})",
    )
    common.add_argument("--mode", choices=["client", "peer"], default="client")
    common.add_argument(
        "--timeout",
        type=_timeout,
        default=5.0,
        metavar="S",
        help="seconds to wait for the session to open, for a service and for each reply "
        "(default 5)",
    )
    add_security_arguments(common)
    p = argparse.ArgumentParser(
        prog="grasp-client",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True)
    plan = sub.add_parser("plan", parents=[common], help="ask for a grasp")
    plan.add_argument("--camera", required=True)
    plan.add_argument("--image", type=Path, help="plan on this PNG/JPEG instead of a frame")
    plan.add_argument("--frame-id", type=int)
    which = plan.add_mutually_exclusive_group()
    which.add_argument("--part", type=int, metavar="INDEX", help="the part with this index")
    for kind, meta, what in (
        ("near_px", ("X", "Y"), "the part nearest this image point"),
        ("near_mm", ("X", "Y"), "the part nearest this table point (calibrated cameras)"),
        ("roi_px", ("X", "Y", "W", "H"), "the parts whose centroid is in this image rectangle"),
        ("roi_mm", ("X0", "Y0", "X1", "Y1"), "the same for a table rectangle, mm"),
    ):
        which.add_argument(
            f"--{kind.replace('_', '-')}", dest=kind, type=float, nargs=len(meta), metavar=meta,
            help=what,
        )  # fmt: skip
    plan.add_argument("--top-k", type=int, metavar="K", help="up to K distinct grasps per part")
    plan.add_argument(
        "--gripper",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a gripper size, e.g. max_opening_px=180 or max_opening_mm=80 (repeatable)",
    )
    plan.add_argument("--json", action="store_true", help="print the whole reply as JSON")
    pub = sub.add_parser("publish", parents=[common], help="publish image files as frames")
    pub.add_argument("source", type=Path, help="a PNG/JPEG file or a folder of them")
    pub.add_argument("--camera", required=True)
    pub.add_argument(
        "--fps", type=_fps, default=10.0, help="frames a second (default 10; 0: unpaced)"
    )
    pub.add_argument("--loop", action="store_true", help="repeat the files forever")
    pub.add_argument(
        "--count",
        type=_count,
        help="stop after this many frames (without --loop, each file is sent once at most)",
    )
    health = sub.add_parser("health", parents=[common], help="print a service's health")
    health.add_argument("--service-id")
    return p


def _part(args: argparse.Namespace) -> PartSelector | None:
    """The part selector the options give (at most one of them; ProtocolError if invalid)."""
    for kind in ("near_px", "near_mm", "roi_px", "roi_mm"):
        value = getattr(args, kind)
        if value is not None:
            return PartSelector(kind, tuple(value))
    return PartSelector.of(args.part)


def _gripper(sizes: list[str]) -> dict[str, float]:
    """``NAME=VALUE`` options as gripper overrides (ProtocolError if malformed)."""
    out = {}
    for item in sizes:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name.strip():
                raise ValueError(item)
            out[name.strip()] = float(value)
        except ValueError as exc:
            raise ProtocolError(f"--gripper takes NAME=VALUE, got {item!r}") from exc
    return out


def _summary(reply: PlanReply) -> str:
    """A few readable lines."""
    lines = [
        f"status: {reply.status}  service: {reply.service_id}  camera: {reply.camera}  "
        f"frame: {reply.frame_id}  plan: {reply.timing_ms.get('plan', math.nan):.2f} ms"
    ]
    for part in reply.parts:
        g = part.grasp
        if g is None:
            lines.append(f"  part #{part.index}: no acceptable grasp")
        else:
            lines.append(
                f"  part #{part.index}: center=({g.center[0]:.1f}, {g.center[1]:.1f}) "
                f"angle={math.degrees(g.angle_rad):.1f}deg width={g.width_px:.1f}px "
                f"cost={g.cost:.3f}"
            )
            t = part.grasp_in_table
            if t is not None:
                lines.append(
                    f"      in {t.frame}: center=({t.center_mm[0]:.1f}, {t.center_mm[1]:.1f}) mm "
                    f"angle={math.degrees(t.angle_rad):.1f}deg width={t.width_mm:.1f}mm"
                )
            if len(part.grasps) > 1:
                lines.append(f"      and {len(part.grasps) - 1} alternative grasp(s)")
    return "\n".join(lines)


def _files(source: Path) -> list[Path]:
    """The image files to publish, sorted (ProtocolError if there are none)."""
    if source.is_dir():
        files = sorted(
            p for p in source.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES and p.is_file()
        )
        if not files:
            raise ProtocolError(f"{source}: no PNG or JPEG files found in this folder")
        return files
    if not source.exists():
        raise ProtocolError(f"{source}: no such file or folder")
    if source.suffix.lower() not in _IMAGE_SUFFIXES:
        raise ProtocolError(f"{source}: only .png, .jpg and .jpeg files can be sent")
    return [source]


def _publish(
    args: argparse.Namespace,
    connect: list[str],
    tls: TlsClientSettings | None,
    credentials: Credentials | None,
) -> int:
    """Publish files at ``--fps``."""
    files = _files(args.source)
    period = 1.0 / args.fps if args.fps > 0 else 0.0
    sent = 0
    with CameraPublisher(
        args.camera,
        cell=args.cell,
        prefix=args.prefix,
        connect=connect,
        mode=args.mode,
        connect_timeout_s=args.timeout,
        tls=tls,
        credentials=credentials,
    ) as cam:
        next_t = time.monotonic()
        while True:
            for f in files:
                if args.count is not None and sent >= args.count:
                    return 0
                if sent:  # pace the frames; none is waited for after the last one
                    next_t += period
                    time.sleep(max(0.0, next_t - time.monotonic()))
                info = cam.publish_file(f)
                sent += 1
                print(f"published {f.name} frame_id={info.frame_id}", flush=True)
            if not args.loop:
                return 0


def _client(
    args: argparse.Namespace,
    connect: list[str],
    tls: TlsClientSettings | None,
    credentials: Credentials | None,
) -> GraspClient:
    """The client the common options ask for."""
    return GraspClient(
        args.cell,
        connect=connect,
        mode=args.mode,
        prefix=args.prefix,
        timeout_s=args.timeout,
        tls=tls,
        credentials=credentials,
    )


@quiet_when_stdout_closes
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    connect = args.connect or [DEFAULT_ENDPOINT]
    try:
        tls, credentials = security_from_args(parser, args)
        if args.command == "publish":
            return _publish(args, connect, tls, credentials)
        if args.command == "health":
            if args.service_id is not None:  # checked before waiting for the session
                check_name("service", args.service_id)
            with _client(args, connect, tls, credentials) as client:
                print(json.dumps(client.health(args.service_id), indent=2))
                return 0
        # The request is checked before the session opens: a mistake in it is reported at
        # once, not after waiting for an endpoint that may not answer.
        part, gripper = _part(args), _gripper(args.gripper)
        PlanRequest(  # checked as it is made
            camera=args.camera, frame_id=args.frame_id, part=part, gripper=gripper, top_k=args.top_k
        )
        # Read once, here: a file that cannot be read is reported before the session opens.
        image = None if args.image is None else encode_file(args.image)[0]
        with _client(args, connect, tls, credentials) as client:
            reply = client.plan(
                args.camera,
                image=image,
                frame_id=args.frame_id,
                part=part,
                top_k=args.top_k,
                gripper=gripper,
            )
            print(json.dumps(reply.raw, indent=2) if args.json else _summary(reply))
            return 0 if reply.status == "ok" else 1
    except ServiceError as exc:
        print(f"grasp-client: service error {exc}", file=sys.stderr)
        return 3
    except (GraspTimeout, ServiceUnavailable) as exc:
        print(f"grasp-client: {exc}", file=sys.stderr)
        return 4
    except (QuadgraspError, OSError) as exc:
        if isinstance(exc, BrokenPipeError) and stdout_closed():
            raise  # see quiet_when_stdout_closes
        print(f"grasp-client: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
