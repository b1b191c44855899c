"""The grasp service on Zenoh: frames in, plan queries answered, health, liveliness, results.

Threads: Zenoh's own callback thread stores frames (cheap) and answers health queries; one
dispatcher takes plan queries from a FIFO channel and hands them to a bounded queue, answering
``busy`` at once when it is full; ``workers`` threads plan and reply. Every query is dropped
right after its reply, so callers never wait for a timeout.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import queue
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any

import cv2
import zenoh
from quadgrasp_client.errors import ProtocolError
from quadgrasp_client.protocol import PROTOCOL_VERSION, FrameInfo, Keys, check_name, error_payload

from service.config import ServiceConfig
from service.errors import RequestError
from service.frames import FrameStore, StoredFrame
from service.handler import finish_plan, handle_plan, prepare_plan
from service.planning import PlannerPool, warm_up
from service.sinks.base import BundleSink, PlanBundle, PlanContext, RecordingLogHandler
from service.sinks.open import open_sinks
from service.stamps import StampWatch

_log = logging.getLogger("service.server")

DRAIN_S = 1.0
"""How long a stopping instance still plans the queries it has queued: well within the
clients' ``GONE_GRACE_S`` (2 s) after its token goes, so that they get these answers. Those
still queued then are answered ``busy``, and the clients ask another instance."""
STOP_TIMEOUT_S = 30.0
"""How long stop() waits for the plans under way before it closes the session under them."""
STOPPING_MESSAGE = "the service instance is stopping; ask another instance"
BUSY_LOG_INTERVAL_S = 1.0
"""Busy replies are logged at most once this often: a storm of them (thousands a second, each
a line) would rotate away the log that explains it; the health reply counts every one."""


def _readable(payload: bytes | None) -> tuple[str | None, str, int]:
    """What a refused request's record can say of it: its request_id (None), camera (``-``)
    and frame_id (0), each where the payload gives a valid one."""
    try:
        obj = json.loads(payload or b"")
    except (ValueError, RecursionError):
        return None, "-", 0
    if not isinstance(obj, dict):
        return None, "-", 0
    rid, camera, frame_id = obj.get("request_id"), obj.get("camera"), obj.get("frame_id")
    try:
        camera = check_name("camera", camera)
    except ProtocolError:
        camera = "-"
    if not (type(frame_id) is int and 0 <= frame_id < 2**63):
        frame_id = 0
    return (rid if isinstance(rid, str) and len(rid) <= 128 else None, camera, frame_id)


@dataclass
class _Job:
    """A plan query taken off the channel, with its bytes already read."""

    query: zenoh.Query
    payload: bytes | None
    attachment: bytes | None
    received: float


class _Counters:
    """Thread-safe service statistics (reported by the health queryable)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.plans_served = 0
        self.errors: dict[str, int] = {}
        self.busy = 0
        self.bad_frames = 0

    def served(self) -> None:
        """One successful plan."""
        with self._lock:
            self.plans_served += 1

    def error(self, code: str) -> None:
        """One error reply."""
        with self._lock:
            self.errors[code] = self.errors.get(code, 0) + 1
            if code == "busy":
                self.busy += 1

    def bad_frame(self) -> None:
        """One camera frame refused."""
        with self._lock:
            self.bad_frames += 1

    def snapshot(self) -> dict[str, Any]:
        """The figures as a dict."""
        with self._lock:
            return {
                "plans_served": self.plans_served,
                "errors": sum(self.errors.values()),
                "errors_by_code": dict(self.errors),
                "busy": self.busy,
                "bad_frames": self.bad_frames,
            }


class GraspService:
    """The service. ``start()`` joins Zenoh and begins serving; ``stop()`` leaves cleanly.

    Examples
    --------
    >>> svc = GraspService(ServiceConfig())  # doctest: +SKIP
    >>> svc.start(); ...; svc.stop()
    """

    def __init__(self, config: ServiceConfig) -> None:
        self.config = config
        self.keys = Keys(config.cell, config.prefix)
        self.store = FrameStore(config.frames_per_camera, max_bytes=config.max_frame_store_bytes)
        self.counters = _Counters()
        self._jobs: queue.Queue[_Job | None] = queue.Queue(maxsize=config.queue_depth)
        self._threads: list[threading.Thread] = []
        self._started = 0.0
        self._session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self.sinks: BundleSink | None = None
        self.planners: PlannerPool | None = None
        self._sequence = itertools.count()
        self._workers = config.workers
        # Set by stop(): queries still queued after then are answered ``busy``, not planned.
        self._drain_until: float | None = None
        self.stamps = StampWatch()
        # Busy replies are logged at most once a BUSY_LOG_INTERVAL_S, with how many went unlogged.
        self._busy_log_lock = threading.Lock()
        self._busy_logged_at = -math.inf
        self._busy_unlogged = 0

    # -- lifecycle -------------------------------------------------------------------------

    def start(self) -> None:
        """Open the session, declare everything, start the threads."""
        cfg = self.config
        self._started = time.monotonic()
        # The worker threads are the parallelism; OpenCV's own thread pool on top of them
        # would oversubscribe the cores (one thread is as fast for one plan, measured).
        cv2.setNumThreads(1)
        self.sinks = open_sinks(cfg)
        self.planners = PlannerPool(cfg.processes) if cfg.processes > 0 else None
        if self.planners is None:
            warm_up()  # the first query should not pay the planner's first-call costs
        self._log_handler = None
        if self.sinks is not None:
            self._log_handler = RecordingLogHandler(self.sinks, cfg.service_id)
            logging.getLogger("service").addHandler(self._log_handler)
        try:
            self._session = session = cfg.zenoh.open_session(self.keys)
        except BaseException:
            # Nothing is declared yet: stop what was started, so that a service that cannot
            # join the network exits without planner or recorder processes behind it.
            self._close_pool_and_sinks()
            raise
        self._plan_queryable = session.declare_queryable(
            self.keys.plan(cfg.service_id), zenoh.handlers.FifoChannel(4 * cfg.queue_depth)
        )
        self._declared += [
            session.declare_subscriber(self.keys.cameras, self._on_frame),
            session.declare_queryable(self.keys.health(cfg.service_id), self._on_health),
            self._plan_queryable,
        ]
        self._results = session.declare_publisher(self.keys.result)
        self._threads = [threading.Thread(target=self._dispatch, name="plan-dispatch", daemon=True)]
        # With planner processes, enough threads to keep each one's jobs in flight.
        self._workers = (
            cfg.workers if self.planners is None else max(cfg.workers, self.planners.capacity)
        )
        self._threads += [
            threading.Thread(target=self._work, name=f"plan-worker-{i}", daemon=True)
            for i in range(self._workers)
        ]
        for t in self._threads:
            t.start()
        # The token goes last: a client that sees it can query at once.
        self._token = session.liveliness().declare_token(self.keys.service(cfg.service_id))
        _log.info(
            "started service_id=%s cell=%s mode=%s listen=%s connect=%s workers=%d "
            "processes=%d queue_depth=%d",
            cfg.service_id,
            cfg.cell,
            cfg.zenoh.mode,
            ",".join(cfg.zenoh.listen),
            ",".join(cfg.zenoh.connect),
            self._workers,
            cfg.processes,
            cfg.queue_depth,
        )

    def stop(self) -> None:
        """Withdraw the token, stop taking queries, answer the queued ones for up to
        :data:`DRAIN_S` and the rest ``busy`` (their clients ask another instance at once),
        finish the plans under way, close."""
        if self._session is None:
            return
        # A client gives a query up GONE_GRACE_S (2 s) after the token of its instance goes.
        # Planning a deep queue took longer than that: answers computed, counted served and
        # recorded, with nobody waiting for them any more.
        self._drain_until = time.monotonic() + DRAIN_S
        self._token.undeclare()
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except zenoh.ZError:
                _log.debug("undeclare failed", exc_info=True)
        dispatcher, workers = self._threads[0], self._threads[1:]
        # The dispatcher ends with the queryable (it queues what Zenoh still held); the
        # workers plan what is queued until DRAIN_S is up, and the rest is answered busy here
        # rather than when a worker next comes free (a long plan would make that too late).
        dispatcher.join(timeout=max(self._drain_until - time.monotonic(), 0.0))
        for t in workers:
            t.join(timeout=max(self._drain_until - time.monotonic(), 0.0))
        self._refuse_queued()
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for t in self._threads:
            t.join(timeout=max(deadline - time.monotonic(), 0.0))
        running = [t.name for t in self._threads if t.is_alive()]
        if running:
            _log.error(
                "%d plan threads still running %.0f s after stop (%s): closing under them; "
                "their queries get no reply",
                len(running),
                STOP_TIMEOUT_S,
                ", ".join(running),
            )
        self._results.undeclare()
        self._session.close()
        self._session = None
        self._close_pool_and_sinks()
        _log.info(
            "stopped service_id=%s %s",
            self.config.service_id,
            " ".join(f"{k}={v}" for k, v in self.counters.snapshot().items()),
        )

    def _refuse_queued(self) -> None:
        """Answer every query still queued ``busy`` (the workers' stop markers stay queued)."""
        markers = 0
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                break
            if job is None:
                markers += 1
            else:
                self._reply_error(job, "busy", STOPPING_MESSAGE)
        for _ in range(markers):
            self._jobs.put(None)

    def _close_pool_and_sinks(self) -> None:
        """Stop the planner processes (after their jobs in flight) and the recording."""
        if self.planners is not None:
            self.planners.close()
        if self.sinks is not None:
            if self._log_handler is not None:
                logging.getLogger("service").removeHandler(self._log_handler)
            self.sinks.close()

    # -- frames and health (Zenoh callback thread) ---------------------------------------

    def _on_frame(self, sample: zenoh.Sample) -> None:
        """Store a camera frame; refuse (and count) malformed ones."""
        try:
            camera = self.keys.camera_of(str(sample.key_expr))
            att = sample.attachment
            info = FrameInfo.from_json(None if att is None else att.to_bytes())
            data = sample.payload.to_bytes()
            if len(data) > self.config.max_frame_bytes:
                raise ProtocolError(f"frame of {len(data)} bytes exceeds max_frame_bytes")
            if info.raw_size is not None and len(data) != info.raw_size:
                raise ProtocolError(
                    f"{info.encoding} {info.width}x{info.height} needs "
                    f"{info.raw_size} bytes, got {len(data)}"
                )
        except ProtocolError as exc:
            self.counters.bad_frame()
            _log.warning("frame refused key=%s reason=%s", sample.key_expr, exc)
            return
        self.stamps.check(camera, info.frame_id, info.stamp_ns)
        self.store.put(camera, StoredFrame(data, info))

    def health(self) -> dict[str, Any]:
        """What the health queryable answers."""
        return {
            "v": PROTOCOL_VERSION,
            "service_id": self.config.service_id,
            "cell": self.config.cell,
            "uptime_s": time.monotonic() - self._started,
            "frames_received": self.store.received,
            "frames_kept_bytes": self.store.bytes,
            **self.counters.snapshot(),
            "queued": self._jobs.qsize(),
            "cameras_forgotten": self.store.cameras_forgotten,
            "planners": None if self.planners is None else self.planners.stats(),
            "recording": None if self.sinks is None else self.sinks.stats(),
            "config": self.config.to_dict(),
        }

    def _on_health(self, query: zenoh.Query) -> None:
        """Answer a health query."""
        with query:
            query.reply(self.keys.health(self.config.service_id), json.dumps(self.health()))

    # -- plan queries ------------------------------------------------------------------

    def _dispatch(self) -> None:
        """Move plan queries from the Zenoh channel to the bounded work queue."""
        try:
            for query in self._plan_queryable.handler:
                payload = query.payload.to_bytes() if query.payload is not None else None
                att = query.attachment.to_bytes() if query.attachment is not None else None
                job = _Job(query, payload, att, time.perf_counter())
                try:
                    self._jobs.put_nowait(job)
                except queue.Full:
                    self._reply_error(
                        job,
                        "busy",
                        f"{self.config.queue_depth} queries already "
                        "queued; retry later or on another replica",
                    )
        except Exception:
            _log.exception("plan dispatcher failed")
        finally:
            for _ in range(self._workers):
                self._jobs.put(None)

    def _work(self) -> None:
        """Plan queued queries until told to stop."""
        while (job := self._jobs.get()) is not None:
            drain_until = self._drain_until
            if drain_until is not None and time.monotonic() >= drain_until:
                self._reply_error(job, "busy", STOPPING_MESSAGE)
                continue
            sequence = next(self._sequence)
            try:
                reply, body = self._plan(job, sequence)
            except RequestError as exc:
                self._reply_error(job, exc.code, exc.message)
                if self.sinks is not None and not exc.recorded:
                    rid, camera, frame_id = _readable(job.payload)
                    self.sinks.submit(
                        PlanBundle(
                            PlanContext.without_frame(
                                stamp_ns=time.time_ns(),
                                service_id=self.config.service_id,
                                request_id=rid,
                                sequence=sequence,
                                camera=camera,
                                frame_id=frame_id,
                            ),
                            error=(exc.code, exc.message),
                        )
                    )
                continue
            except Exception as exc:  # a bug: answer, log, keep serving
                _log.error("internal error: %s\n%s", exc, traceback.format_exc())
                self._reply_error(job, "internal", f"{type(exc).__name__}: {exc}")
                continue
            self._reply_ok(job, reply, body)

    def _plan(self, job: _Job, sequence: int) -> tuple[bytes, dict[str, Any]]:
        """Answer one plan query: here, or in a planner process when there is a pool."""
        if self.planners is None:
            return handle_plan(
                job.payload,
                job.attachment,
                store=self.store,
                config=self.config,
                sinks=self.sinks,
                sequence=sequence,
            )
        plan_job = prepare_plan(job.payload, job.attachment, store=self.store, config=self.config)
        outcome = self.planners.run(
            plan_job, config=self.config, record=self.sinks is not None, sequence=sequence
        )
        return finish_plan(outcome, sinks=self.sinks)

    def _reply_ok(self, job: _Job, reply: bytes, body: dict[str, Any]) -> None:
        """Send a plan reply and publish it for monitors."""
        try:
            with job.query as query:
                query.reply(self.keys.plan(self.config.service_id), reply)
        except zenoh.ZError as exc:  # the session closed under a plan that outlived stop()
            _log.warning("plan reply not sent: %s", exc)
            return
        self.counters.served()
        self._publish_result(reply)
        grasp = body.get("grasp")
        _log.info(
            "plan ok request_id=%s camera=%s frame_id=%s status=%s cost=%s ms=%.2f",
            body.get("request_id"),
            body.get("camera"),
            body.get("frame_id"),
            body.get("status"),
            None if grasp is None else f"{grasp['cost']:.3f}",
            (time.perf_counter() - job.received) * 1e3,
        )

    def _reply_error(self, job: _Job, code: str, message: str) -> None:
        """Send an error reply (and publish it for monitors)."""
        try:
            with job.query as query:
                query.reply_err(error_payload(code, message))
        except zenoh.ZError as exc:  # as in _reply_ok
            _log.warning("error reply (%s) not sent: %s", code, exc)
            return
        self.counters.error(code)
        self._publish_result(
            json.dumps(
                {
                    "v": PROTOCOL_VERSION,
                    "service_id": self.config.service_id,
                    "request_id": _readable(job.payload)[0],
                    "error": {"code": code, "message": message},
                }
            )
        )
        if code == "busy":
            now = time.monotonic()
            with self._busy_log_lock:
                if now - self._busy_logged_at < BUSY_LOG_INTERVAL_S:
                    self._busy_unlogged += 1
                    return
                unlogged, self._busy_unlogged, self._busy_logged_at = self._busy_unlogged, 0, now
            if unlogged:
                message += f" (and {unlogged} busy replies before this one, not logged)"
        _log.info("plan error code=%s message=%s", code, message[:300])

    def _publish_result(self, payload: bytes | str) -> None:
        """Put a copy of a reply on the result key, for monitors."""
        try:
            self._results.put(payload)
        except zenoh.ZError as exc:  # as in _reply_ok
            _log.warning("result not published: %s", exc)
