"""``GraspClient`` (sync) and ``AsyncGraspClient`` (asyncio): ask the service for grasps.

Both discover service instances through their liveliness tokens, send each query to the live
one with the fewest of this client's queries outstanding (ties in turn), and turn error
replies into typed exceptions carrying the code.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np
import zenoh
from numpy.typing import NDArray

from quadgrasp_client.errors import (
    Busy,
    GraspTimeout,
    ProtocolError,
    QuadgraspError,
    ServiceUnavailable,
    service_error,
)
from quadgrasp_client.frames import encode_array, encode_bytes, encode_file
from quadgrasp_client.protocol import (
    DEFAULT_PREFIX,
    Keys,
    PartSelector,
    PlanRequest,
    check_name,
    parse_error,
    parse_reply,
)
from quadgrasp_client.results import PlanReply
from quadgrasp_client.session import (
    DEFAULT_ENDPOINT,
    Credentials,
    Mode,
    TlsClientSettings,
    checked_timeout,
    open_session,
)

ImageArg = NDArray[np.uint8] | str | Path | bytes | bytearray | memoryview | None

GONE_GRACE_S = 2.0
"""How long a query still waits for its answer once the liveliness token of the service
instance it was sent to goes. An instance stopping cleanly (SIGINT, SIGTERM) withdraws its
token first, plans the queries it has queued for 1 s more and answers the rest ``busy`` (asked
of another instance at once); one that died never answers, and a router does not always end
such a query: after this the query is given up on (and asked of another live instance)."""


class _ClientCore:
    """What both clients share: the session, the live services, requests and replies."""

    def __init__(
        self,
        cell: str = "cell0",
        *,
        connect: Sequence[str] = (DEFAULT_ENDPOINT,),
        mode: Mode = "client",
        listen: Sequence[str] = (),
        prefix: str = DEFAULT_PREFIX,
        timeout_s: float = 5.0,
        session: zenoh.Session | None = None,
        tls: TlsClientSettings | None = None,
        credentials: Credentials | None = None,
    ) -> None:
        self.keys = Keys(cell, prefix)
        self.timeout_s = checked_timeout("timeout_s", timeout_s)
        self._own_session = session is None
        self._session = session or open_session(
            mode=mode,
            connect=connect,
            listen=listen,
            connect_timeout_s=timeout_s,
            tls=tls,
            credentials=credentials,
        )
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._live: list[str] = []
        self._next = 0
        self._outstanding: dict[str, int] = {}  # this client's queries in flight, by service
        # What to call when a service's token goes, per service: its queries in flight.
        self._watchers: dict[str, list[Callable[[], None]]] = {}
        try:
            self._tokens = self._session.liveliness().declare_subscriber(
                self.keys.services, self._on_token, history=True
            )
        except zenoh.ZError as exc:  # e.g. a ``session`` that is closed
            if self._own_session:
                self._session.close()
            raise QuadgraspError(f"cannot watch the services of {self.keys.cell}: {exc}") from exc
        self._closed = False

    def _on_token(self, sample: zenoh.Sample) -> None:
        """Track service instances appearing and disappearing."""
        try:
            sid = self.keys.service_of(str(sample.key_expr))
        except ProtocolError:
            return
        gone: list[Callable[[], None]] = []
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT and sid not in self._live:
                self._live.append(sid)
                self._live.sort()
            elif sample.kind == zenoh.SampleKind.DELETE:
                if sid in self._live:
                    self._live.remove(sid)
                gone = self._watchers.pop(sid, [])
            self._changed.notify_all()
        if gone:
            timer = threading.Timer(GONE_GRACE_S, lambda: [on_gone() for on_gone in gone])
            timer.daemon = True
            timer.start()

    def _watch(self, sid: str, on_gone: Callable[[], None], *, picked: bool) -> None:
        """Call ``on_gone`` (once, on another thread) :data:`GONE_GRACE_S` after ``sid``'s
        token goes, unless :meth:`_unwatch` comes first; at once if ``sid`` was ``picked``
        from the live ones and has gone since (nothing was sent to it yet). A query to a
        service that died may otherwise never end before its timeout (a router can lose the
        end of a query routed to a session that is going)."""
        with self._lock:
            gone = picked and sid not in self._live
            if not gone:
                self._watchers.setdefault(sid, []).append(on_gone)
        if gone:
            on_gone()

    def _unwatch(self, sid: str, on_gone: Callable[[], None]) -> None:
        """Stop watching ``sid`` for ``on_gone`` (no-op if it already fired)."""
        with self._lock:
            watchers = self._watchers.get(sid)
            if watchers is not None and on_gone in watchers:
                watchers.remove(on_gone)
                if not watchers:
                    del self._watchers[sid]

    def closed_error(self) -> QuadgraspError:
        """What a query of a closed client raises (also one that was waiting or in flight)."""
        return QuadgraspError(f"this client of cell {self.keys.cell!r} is closed")

    def _timeout(self, timeout_s: float | None) -> float:
        """A call's timeout: the client's default, or ``timeout_s`` checked as the
        constructor checks it. Every call asks for it first: QuadgraspError once closed."""
        if self._closed:
            raise self.closed_error()
        return self.timeout_s if timeout_s is None else checked_timeout("timeout_s", timeout_s)

    def services(self) -> list[str]:
        """The service ids currently alive for the cell, sorted."""
        with self._lock:
            return list(self._live)

    def _pick(
        self,
        service_id: str | None,
        deadline: float,
        timeout_s: float,
        exclude: frozenset[str] = frozenset(),
    ) -> str:
        """A live service, counted as having one more query outstanding until
        :meth:`_release`: the one asked for, else, among the live ones not in ``exclude``
        (waiting for one), the one with the fewest of this client's queries outstanding, ties
        broken in turn (so one query at a time goes round robin). Waits until the monotonic
        ``deadline``; ``timeout_s`` is the whole timeout, for the ServiceUnavailable."""
        if service_id is not None:
            sid = check_name("service", service_id)
            with self._lock:
                self._outstanding[sid] = self._outstanding.get(sid, 0) + 1
            return sid
        with self._changed:
            while not (candidates := [s for s in self._live if s not in exclude]):
                if self._closed:
                    raise self.closed_error()
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ServiceUnavailable(self.keys.cell, timeout_s)
                self._changed.wait(left)
            start = self._next % len(candidates)
            self._next += 1
            # min() keeps the first of equals: the rotation from ``start`` breaks the ties.
            in_turn = candidates[start:] + candidates[:start]
            sid = min(in_turn, key=lambda s: self._outstanding.get(s, 0))
            self._outstanding[sid] = self._outstanding.get(sid, 0) + 1
            return sid

    def _release(self, sid: str) -> None:
        """One query to ``sid`` is over (answered, failed or given up on)."""
        with self._lock:
            left = self._outstanding.get(sid, 0) - 1
            if left > 0:
                self._outstanding[sid] = left
            else:
                self._outstanding.pop(sid, None)

    def _request(
        self,
        camera: str,
        *,
        frame_id: int | None,
        part: int | PartSelector | None,
        top_k: int | None,
        gripper: Mapping[str, float] | None,
        config: Mapping[str, Any] | None,
        image: ImageArg,
        color_order: str = "bgr",
    ) -> tuple[PlanRequest, bytes | None]:
        """The request and, when the query carries its own image, the attachment bytes
        (ProtocolError for anything the service would refuse, before the image is read)."""
        for name, value in (("gripper", gripper), ("config", config)):
            if value is not None and not isinstance(value, Mapping):
                raise ProtocolError(
                    f"{name} must be a mapping of field overrides (e.g. "
                    f"{{'max_opening_px': 180}}), got {type(value).__name__}"
                )
        req = PlanRequest(
            camera=check_name("camera", camera),
            frame_id=frame_id,
            part=PartSelector.of(part),
            top_k=top_k,
            gripper=dict(gripper or {}),
            config=dict(config or {}),
            request_id=uuid.uuid4().hex,
        )
        if image is None:
            return req, None
        fid = req.frame_id or 0
        if isinstance(image, np.ndarray):
            data, info = encode_array(image, frame_id=fid, color_order=color_order)
        elif isinstance(image, (bytes, bytearray, memoryview)):
            data, info = encode_bytes(image, frame_id=fid)
        elif isinstance(image, (str, os.PathLike)):
            data, info = encode_file(image, frame_id=fid)
        else:
            raise ProtocolError(
                "image must be a uint8 numpy array, PNG/JPEG bytes or the path of a PNG/JPEG "
                f"file, got {type(image).__name__}",
                code="bad_image",
            )
        return replace(req, image=info), data

    @staticmethod
    def _raise_error(reply: zenoh.Reply, what: str, timeout_s: float) -> None:
        """Raise the typed exception of an error reply.

        Zenoh itself answers a query that timed out with a bare ``Timeout`` error reply (the
        service's errors are always JSON); that becomes GraspTimeout, not a service error.
        """
        assert reply.err is not None
        data = reply.err.payload.to_bytes()
        if data == b"Timeout":
            raise GraspTimeout(what, timeout_s)
        raise service_error(*parse_error(data))

    def _result(
        self, reply: zenoh.Reply, req: PlanRequest, what: str, timeout_s: float
    ) -> PlanReply:
        """A reply as a PlanReply, or the typed exception of an error reply."""
        if reply.ok is not None:
            parsed = PlanReply.from_dict(parse_reply(reply.ok.payload.to_bytes()))
            if parsed.request_id != req.request_id:
                raise ProtocolError(
                    f"reply for request {parsed.request_id!r} received for {req.request_id!r}"
                )
            return parsed
        self._raise_error(reply, what, timeout_s)
        raise AssertionError("unreachable")

    def _health(self, reply: zenoh.Reply, what: str, timeout_s: float) -> dict[str, Any]:
        """A health reply's object, or the typed exception of an error reply."""
        if reply.ok is None:
            self._raise_error(reply, what, timeout_s)
        assert reply.ok is not None
        try:
            value = json.loads(reply.ok.payload.to_bytes())
        except ValueError as exc:  # not UTF-8 JSON (JSONDecodeError, UnicodeDecodeError)
            raise ProtocolError(f"health reply is not UTF-8 JSON: {exc}") from exc
        if not isinstance(value, dict):
            raise ProtocolError("health reply is not a JSON object")
        return value

    def _close(self) -> None:
        """Undeclare and close what this client opened; closing again does nothing. Queries
        waiting for a service, or in flight, end with :meth:`closed_error`."""
        with self._changed:
            if self._closed:
                return
            self._closed = True
            self._changed.notify_all()  # queries waiting for a live service
        try:
            self._tokens.undeclare()
        finally:
            if self._own_session:
                self._session.close()


def _left(deadline: float, what: str, timeout_s: float) -> float:
    """Seconds left until ``deadline`` (monotonic), or the GraspTimeout of ``timeout_s``."""
    left = deadline - time.monotonic()
    if left <= 0:
        raise GraspTimeout(what, timeout_s)
    return left


def _session_error(what: str, exc: zenoh.ZError) -> QuadgraspError:
    """A query that Zenoh refused to send (its session is closed, ...)."""
    return QuadgraspError(f"{what}: the zenoh session cannot send it: {exc}")


def ended_without_reply(what: str, timeout_s: float) -> GraspTimeout:
    """The GraspTimeout of a query that Zenoh ended without any reply, before its timeout (a
    query that times out gets Zenoh's ``Timeout`` error reply instead): no queryable took it,
    e.g. it was on its way while the service instance stopped, or an ACL dropped it."""
    return GraspTimeout(
        what,
        timeout_s,
        reason="the query ended without a reply: no service instance took it "
        "(it was stopping or gone, or access control refused the query)",
    )


class _GoneWatch:
    """Ends the wait for one query when the service instance it was sent to goes away.

    Used as a context manager around the query: :meth:`watch` arranges for ``on_gone`` to be
    called :data:`GONE_GRACE_S` after ``sid``'s liveliness token goes (at once if ``sid`` was
    ``picked`` from the live ones and has gone since), unless the block has ended by then.

    Parameters
    ----------
    core : _ClientCore
        The client whose liveliness subscriber reports the token going.
    sid : str
        The service instance the query is sent to.
    picked : bool
        ``sid`` was picked from the live instances (not pinned by the caller): if it is no
        longer alive when watched, nothing will answer.
    """

    def __init__(self, core: _ClientCore, sid: str, *, picked: bool) -> None:
        self._core = core
        self._sid = sid
        self._picked = picked
        self._on_gone: Callable[[], None] | None = None
        self.gone = False  # the instance went away before the query ended

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def watch(self, on_gone: Callable[[], None]) -> None:
        """Call ``on_gone`` (once, on another thread, or at once here) when the instance is
        taken to be gone, if the query has not ended by then: its query will not be
        answered, so end the wait."""
        assert self._on_gone is None

        def fire() -> None:
            if self._on_gone is not fire:  # that query is over
                return
            self.gone = True
            on_gone()

        self._on_gone = fire
        self._core._watch(self._sid, fire, picked=self._picked)

    def close(self) -> None:
        """The query is over: stop watching (no-op if not watching)."""
        if self._on_gone is not None:
            self._core._unwatch(self._sid, self._on_gone)
            self._on_gone = None

    def no_reply(self, what: str, timeout_s: float) -> GraspTimeout:
        """The GraspTimeout of the query, which ended without a reply: its instance went
        away, or (Zenoh ended it) none took it."""
        if self.gone:
            return GraspTimeout(
                what, timeout_s, reason="the service instance went away before answering"
            )
        return ended_without_reply(what, timeout_s)


class _Attempts:
    """Which replica to ask next for one query, and whether to ask another after a failure.

    Plan queries change nothing, so a query that a replica timed out on (it died
    mid-request) or was busy with is asked again of the next live replica not yet tried,
    within the query's one timeout, unless the caller pinned a ``service_id``. Used as a
    context manager: the replica being asked counts the query as outstanding until the
    attempt fails or the block ends.
    """

    def __init__(self, core: _ClientCore, service_id: str | None, timeout_s: float) -> None:
        self._core = core
        self._service_id = service_id
        self._timeout_s = timeout_s
        self._deadline = time.monotonic() + timeout_s
        self._tried: set[str] = set()
        self._asking: str | None = None
        self._gone: _GoneWatch | None = None  # the current attempt's

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self._done()

    def _done(self) -> None:
        """The current attempt is over."""
        if self._asking is not None:
            if self._gone is not None:
                self._gone.close()
                self._gone = None
            self._core._release(self._asking)
            self._asking = None

    @property
    def gone(self) -> _GoneWatch:
        """The current attempt's watch on its replica: :meth:`_GoneWatch.watch` ends the wait
        :data:`GONE_GRACE_S` after the replica goes away, so that another one is asked."""
        assert self._gone is not None
        return self._gone

    def left(self) -> float:
        """Seconds left of the query's one timeout (GraspTimeout when none is)."""
        tried = ", ".join(sorted(self._tried)) or "no instance"
        return _left(self._deadline, f"plan query ({tried} tried)", self._timeout_s)

    def next(self) -> tuple[str, float]:
        """The replica to ask and the time left then (GraspTimeout when none is left):
        waiting for a live replica takes from the same timeout."""
        self._done()
        self.left()
        self._asking = self._core._pick(
            self._service_id, self._deadline, self._timeout_s, frozenset(self._tried)
        )
        self._gone = _GoneWatch(self._core, self._asking, picked=self._service_id is None)
        return self._asking, self.left()

    def failed(self, sid: str, exc: GraspTimeout | Busy) -> None:
        """Note a failure; re-raise ``exc`` unless another live replica should be asked (a
        timeout as the query's, of its whole ``timeout_s``: the attempt had what was left)."""
        self._done()
        self._tried.add(sid)
        with self._core._lock:
            last = self._service_id is not None or not any(
                s not in self._tried for s in self._core._live
            )
        if not last:
            return
        if isinstance(exc, GraspTimeout) and exc.timeout_s != self._timeout_s:
            # The query's whole timeout, over every replica it was asked of.
            what = exc.what
            if len(self._tried) > 1:
                what = f"plan query ({', '.join(sorted(self._tried))} tried)"
            raise GraspTimeout(what, self._timeout_s, reason=exc.reason) from exc
        raise exc


class GraspClient(_ClientCore):
    """Synchronous client of the grasp service.

    Parameters
    ----------
    cell : str
        The cell whose service to ask.
    connect : sequence of str
        Zenoh endpoints (a router, or the service itself). Default ``tcp/127.0.0.1:7447``.
    mode : {"client", "peer"}
        Zenoh session mode. Default ``"client"``.
    listen : sequence of str
        Listen endpoints in peer mode (none by default).
    prefix : str
        Key prefix. Default ``quadgrasp``.
    timeout_s : float
        Default timeout of each query, of waiting for a service, and of the first connection.
        Default 5 s.
    session : zenoh.Session, optional
        Use this session instead of opening one (it is then not closed by :meth:`close`).
    tls : quadgrasp_client.session.TlsClientSettings, optional
        Connect over TLS (``tls/HOST:PORT`` endpoints), checking the other side against this
        CA, with a client certificate for mutual TLS if it has one. See docs/security.md.
    credentials : quadgrasp_client.session.Credentials, optional
        User name and password for Zenoh's user/password authentication.

    Notes
    -----
    Replicas: with several service instances alive for the cell, each query goes to the one
    with the fewest of this client's queries outstanding, ties broken round robin. One query
    at a time therefore goes round robin; queries in flight together (threads sharing the
    client) steer clear of a replica that is slow to answer (overloaded, or on a busy
    machine). A query a replica times out on or answers ``busy`` is asked again of another
    live one within the same timeout, unless ``service_id`` pins one.

    Examples
    --------
    >>> with GraspClient("cell0") as client:  # doctest: +SKIP
    ...     reply = client.plan("cam0")
    ...     print(reply.grasp)
    """

    def wait_for_service(self, timeout_s: float | None = None) -> str:
        """Block until a service instance is alive; its id. ServiceUnavailable on timeout."""
        t = self._timeout(timeout_s)
        with self._changed:
            deadline = time.monotonic() + t
            while not self._live:
                if self._closed:
                    raise self.closed_error()
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ServiceUnavailable(self.keys.cell, t)
                self._changed.wait(left)
            return self._live[0]

    def plan(
        self,
        camera: str,
        *,
        frame_id: int | None = None,
        part: int | PartSelector | None = None,
        top_k: int | None = None,
        gripper: Mapping[str, float] | None = None,
        config: Mapping[str, Any] | None = None,
        image: ImageArg = None,
        color_order: str = "bgr",
        timeout_s: float | None = None,
        service_id: str | None = None,
    ) -> PlanReply:
        """Ask for a grasp on ``camera``'s latest (or ``frame_id``) frame.

        Parameters
        ----------
        camera : str
            Camera name.
        frame_id : int, optional
            A frame the service still keeps; default the latest.
        part : int or PartSelector, optional
            Answer for one part: an index, or ``PartSelector("near_px", (x, y))``,
            ``("near_mm", (x, y))``, ``("roi_px", (x, y, w, h))``,
            ``("roi_mm", (x_min, y_min, x_max, y_max))``. No match raises PartNotFound.
        top_k : int, optional
            Up to this many distinct grasps per part, best first (``PartResult.grasps``).
        gripper, config : mapping, optional
            ``Gripper`` / ``PlannerConfig`` field overrides, e.g. ``{"max_opening_px": 180}``;
            for a calibrated camera the sizes may be in mm (``{"max_opening_mm": 80}``).
        image : numpy.ndarray, bytes or path, optional
            Plan on this image instead of a stored frame (sent in the query's attachment): a
            HxW uint8 array (mono8) or HxWx3 (in ``color_order``), PNG/JPEG bytes, or the
            path of a PNG/JPEG file.
        color_order : {"bgr", "rgb"}
            The channel order of a 3-channel ``image`` array (OpenCV's is BGR; PIL's,
            imageio's and many camera SDKs' RGB). Default ``"bgr"``.
        timeout_s : float, optional
            Default: the client's ``timeout_s``.
        service_id : str, optional
            Ask this instance; default: the live instance with the fewest of this client's
            queries outstanding (ties in turn), and a query that one times out on (it died
            mid-request) or is busy with is asked again of another live instance within the
            same timeout (plan queries change nothing, so this is safe).

        Raises
        ------
        GraspTimeout, ServiceUnavailable, ServiceError (by code), ProtocolError
        """
        t = self._timeout(timeout_s)
        req, data = self._request(
            camera,
            frame_id=frame_id,
            part=part,
            top_k=top_k,
            gripper=gripper,
            config=config,
            image=image,
            color_order=color_order,
        )
        with _Attempts(self, service_id, t) as attempts:
            while True:
                sid, left = attempts.next()
                what = f"plan query to {sid}"
                try:
                    reply = self._get(
                        self.keys.plan(sid),
                        what,
                        left,
                        attempts.gone,
                        payload=req.to_json(),
                        attachment=data,
                    )
                    return self._result(reply, req, what, left)
                except (GraspTimeout, Busy) as exc:
                    attempts.failed(sid, exc)

    def health(
        self, service_id: str | None = None, *, timeout_s: float | None = None
    ) -> dict[str, Any]:
        """The health reply of one instance.

        Parameters
        ----------
        service_id : str, optional
            Ask this instance; default: the first alive (waiting for one, within the same
            timeout). Never asked again of another instance.
        timeout_s : float, optional
            Default: the client's ``timeout_s``.

        Returns
        -------
        dict
            The reply's JSON object (docs/protocol.md, *Health*).

        Raises
        ------
        GraspTimeout
            No reply within the timeout; or, with its ``reason``, none will come: the
            instance's liveliness token went while the query was in flight (the query is
            given up :data:`GONE_GRACE_S` after that, as plan queries are), or Zenoh ended
            the query without a reply (e.g. no instance ``service_id`` is alive).
        ServiceUnavailable
            No ``service_id`` given and no instance alive within the timeout.
        ServiceError, ProtocolError
            An error reply, or a reply that is not a JSON object.
        """
        t = self._timeout(timeout_s)
        deadline = time.monotonic() + t
        sid = check_name(
            "service", service_id if service_id is not None else self.wait_for_service(t)
        )
        what = f"health query to {sid}"
        # The wait for an instance took from the same timeout.
        left = _left(deadline, what, t)
        with _GoneWatch(self, sid, picked=service_id is None) as gone:
            return self._health(self._get(self.keys.health(sid), what, left, gone), what, t)

    def _get(
        self,
        key: str,
        what: str,
        timeout_s: float,
        gone: _GoneWatch,
        *,
        payload: bytes | None = None,
        attachment: bytes | None = None,
    ) -> zenoh.Reply:
        """The first reply of a query to one instance; the query is cancelled (and raises
        ``gone``'s GraspTimeout) when ``gone`` finds the instance gone meanwhile."""
        cancel = zenoh.CancellationToken()
        gone.watch(cancel.cancel)
        if gone.gone:  # picked, and gone before anything was sent: ask another instance
            raise gone.no_reply(what, timeout_s)
        try:
            for reply in self._session.get(
                key,
                payload=payload,
                attachment=attachment,
                timeout=timeout_s,
                cancellation_token=cancel,
            ):
                return reply
        except zenoh.ZError as exc:  # e.g. a ``session`` given to it, closed since
            if self._closed:
                raise self.closed_error() from exc
            if gone.gone:  # cancelled as the instance went: another one is asked
                raise gone.no_reply(what, timeout_s) from exc
            raise _session_error(what, exc) from exc
        if self._closed:
            raise self.closed_error()
        raise gone.no_reply(what, timeout_s)

    def close(self) -> None:
        """Close the session (if this client opened it). Closing again does nothing; a query
        after it raises QuadgraspError."""
        self._close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class AsyncGraspClient(_ClientCore):
    """asyncio client of the grasp service; same parameters as :class:`GraspClient`.

    Queries do not block the event loop: replies arrive through Zenoh callbacks and resolve
    futures on the loop. The constructor does: it opens the Zenoh session, waiting up to
    ``timeout_s`` for the first connection, so make the client before the loop has other
    work, or in ``await asyncio.to_thread(AsyncGraspClient, ...)``.

    Examples
    --------
    >>> async with AsyncGraspClient("cell0") as client:  # doctest: +SKIP
    ...     reply = await client.plan("cam0")
    """

    async def wait_for_service(self, timeout_s: float | None = None) -> str:
        """Wait until a service instance is alive; its id. ServiceUnavailable on timeout."""
        t = self._timeout(timeout_s)
        return await self._wait_live(t, t)

    async def _wait_live(self, wait_s: float, timeout_s: float) -> str:
        """The first live instance, waiting at most ``wait_s`` (ServiceUnavailable naming
        ``timeout_s``, the caller's whole timeout)."""
        deadline = time.monotonic() + wait_s
        while True:
            if self._closed:
                raise self.closed_error()
            live = self.services()
            if live:
                return live[0]
            if time.monotonic() >= deadline:
                raise ServiceUnavailable(self.keys.cell, timeout_s)
            await asyncio.sleep(0.01)

    async def _get(
        self,
        key: str,
        what: str,
        timeout_s: float,
        gone: _GoneWatch,
        *,
        payload: bytes | None = None,
        attachment: bytes | None = None,
    ) -> zenoh.Reply:
        """The first reply of a query to one instance, awaited on the loop; the wait also
        ends (``gone``'s GraspTimeout) when ``gone`` finds the instance gone meanwhile."""
        loop = asyncio.get_running_loop()
        done: asyncio.Future[zenoh.Reply] = loop.create_future()
        cancel = zenoh.CancellationToken()

        def settle(reply: zenoh.Reply | None) -> None:
            if done.done():
                return
            if reply is not None:
                done.set_result(reply)
            elif self._closed:
                done.set_exception(self.closed_error())
            else:
                done.set_exception(gone.no_reply(what, timeout_s))

        def to_loop(reply: zenoh.Reply | None) -> None:
            # From Zenoh's threads. The loop may be closed by now: a query given up on (the
            # task cancelled) is cancelled below, but a callback can already be on its way.
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(settle, reply)

        def on_end() -> None:
            # Called when the query is finished: after its replies (a timed-out query gets
            # Zenoh's Timeout error reply first), or without any.
            to_loop(None)

        def on_gone() -> None:
            cancel.cancel()
            on_end()

        gone.watch(on_gone)
        if gone.gone:  # picked, and gone before anything was sent: ask another instance
            done.cancel()  # nothing will await it (its settle, already scheduled, is a no-op)
            raise gone.no_reply(what, timeout_s)
        try:
            self._session.get(
                key,
                zenoh.handlers.Callback(to_loop, on_end),
                payload=payload,
                attachment=attachment,
                timeout=timeout_s,
                cancellation_token=cancel,
            )
        except zenoh.ZError as exc:  # e.g. a ``session`` given to it, closed since
            if self._closed:
                raise self.closed_error() from exc
            raise _session_error(what, exc) from exc
        try:
            # The extra second only guards against a lost end-of-query notification.
            return await asyncio.wait_for(done, timeout_s + 1.0)
        except GraspTimeout:
            raise  # the query's own (a TimeoutError too)
        except TimeoutError:
            raise GraspTimeout(what, timeout_s) from None
        finally:
            # Answered, failed, or the awaiting task was cancelled: end the query (no-op
            # when it is over), so that it neither runs on nor calls back later.
            cancel.cancel()

    async def plan(
        self,
        camera: str,
        *,
        frame_id: int | None = None,
        part: int | PartSelector | None = None,
        top_k: int | None = None,
        gripper: Mapping[str, float] | None = None,
        config: Mapping[str, Any] | None = None,
        image: ImageArg = None,
        color_order: str = "bgr",
        timeout_s: float | None = None,
        service_id: str | None = None,
    ) -> PlanReply:
        """Like :meth:`GraspClient.plan`, awaited."""
        t = self._timeout(timeout_s)
        req, data = self._request(
            camera,
            frame_id=frame_id,
            part=part,
            top_k=top_k,
            gripper=gripper,
            config=config,
            image=image,
            color_order=color_order,
        )
        with _Attempts(self, service_id, t) as attempts:
            if service_id is None:
                # Waited for here, on the loop (the pick in next() would block it), and out of
                # the query's one timeout.
                await self._wait_live(attempts.left(), t)
            while True:
                sid, left = attempts.next()
                what = f"plan query to {sid}"
                try:
                    reply = await self._get(
                        self.keys.plan(sid),
                        what,
                        left,
                        attempts.gone,
                        payload=req.to_json(),
                        attachment=data,
                    )
                    return self._result(reply, req, what, left)
                except (GraspTimeout, Busy) as exc:
                    attempts.failed(sid, exc)

    async def health(
        self, service_id: str | None = None, *, timeout_s: float | None = None
    ) -> dict[str, Any]:
        """Like :meth:`GraspClient.health`, awaited."""
        t = self._timeout(timeout_s)
        deadline = time.monotonic() + t
        sid = check_name(
            "service", service_id if service_id is not None else await self.wait_for_service(t)
        )
        what = f"health query to {sid}"
        left = _left(deadline, what, t)  # the wait for an instance took from the same timeout
        with _GoneWatch(self, sid, picked=service_id is None) as gone:
            reply = await self._get(self.keys.health(sid), what, left, gone)
            return self._health(reply, what, t)

    async def close(self) -> None:
        """Close the session (if this client opened it). Closing again does nothing; a query
        after it raises QuadgraspError."""
        self._close()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()
