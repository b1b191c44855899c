"""10,000 random and mutated payloads against a live service: every query gets exactly one
reply (ok or error) within its timeout, the service never dies, and a valid query still
answers correctly afterwards."""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
from quadgrasp_client import GraspClient
from quadgrasp_client.protocol import ERROR_CODES, FrameInfo, Keys, PlanRequest, parse_error
from quadgrasp_client.session import open_session

from planner_core import plan_grasp
from planner_core.result import strip_timing
from planner_core.scenes import make_part, render_scene
from tests.conftest import ServiceProcess

N_PAYLOADS = 10_000


def _small_scene(seed: int) -> np.ndarray:
    part = make_part("circle", center_xy=(48, 40), size_px=40)
    return np.ascontiguousarray(render_scene([part], size_hw=(80, 96), seed=seed).image)


def _mutate(data: bytes, rng: np.random.Generator) -> bytes:
    """Flip, delete, insert or truncate a few bytes."""
    b = bytearray(data)
    for _ in range(int(rng.integers(1, 6))):
        op = rng.integers(0, 4)
        if not b:
            break
        i = int(rng.integers(0, len(b)))
        if op == 0:
            b[i] = int(rng.integers(0, 256))
        elif op == 1:
            del b[i]
        elif op == 2:
            b.insert(i, int(rng.integers(0, 256)))
        else:
            del b[i:]
    return bytes(b)


def _random_json(rng: np.random.Generator) -> object:
    """Requests with plausible keys and implausible values."""
    values: list[object] = [
        None,
        True,
        7,
        -1,
        2**70,
        1.5,
        "x",
        "a/b",
        "",
        [],
        {},
        [1, 2],
        {"max_opening_px": -3},
        {"max_level": 99},
        "cam0",
        1,
    ]
    keys = ["v", "camera", "frame_id", "part", "gripper", "config", "request_id", "image", "zzz"]
    obj = {k: values[int(rng.integers(0, len(values)))] for k in keys if rng.random() < 0.6}
    if rng.random() < 0.5:
        obj["v"] = 1
    if rng.random() < 0.5:
        obj["camera"] = "cam0"
    return obj


def test_ten_thousand_payloads(service: ServiceProcess) -> None:
    rng = np.random.default_rng(2026)
    keys = Keys("cell0")
    base = _small_scene(0)
    png = bytes(cv2.imencode(".png", base)[1])
    raw_info = FrameInfo("mono8", 0, 0, width=base.shape[1], height=base.shape[0])
    valid_raw = PlanRequest("fuzz", image=raw_info, request_id="v").to_json()
    valid_png = PlanRequest("fuzz", image=FrameInfo("png", 0, 0), request_id="p").to_json()
    session = open_session(connect=[service.endpoint])
    publisher = session.declare_publisher(keys.camera("cam0"))
    counts = {"ok": 0, "error": 0}
    codes: dict[str, int] = {}
    t0 = time.monotonic()
    try:
        for i in range(N_PAYLOADS):
            kind = i % 5
            attachment: bytes | None = None
            if kind == 0:
                payload = bytes(rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8))
            elif kind == 1:
                payload = json.dumps(_random_json(rng)).encode()
            elif kind == 2:
                payload, attachment = _mutate(valid_raw, rng), base.tobytes()
            elif kind == 3:
                payload, attachment = valid_png, _mutate(png, rng)
            else:
                payload, attachment = valid_raw, _mutate(base.tobytes(), rng)
            replies = list(
                session.get(
                    keys.plan(service.service_id),
                    payload=payload,
                    attachment=attachment,
                    timeout=10,
                )
            )
            assert len(replies) == 1, (i, payload[:80])
            reply = replies[0]
            if reply.ok is not None:
                counts["ok"] += 1
                json.loads(reply.ok.payload.to_bytes())
            else:
                assert reply.err is not None
                code = parse_error(reply.err.payload.to_bytes())[0]
                assert code in ERROR_CODES, code
                assert code not in ("internal", "busy"), (i, code, payload[:80])
                counts["error"] += 1
                codes[code] = codes.get(code, 0) + 1
            if i % 10 == 0:  # garbage on the camera key too
                publisher.put(_mutate(png, rng), attachment=_mutate(raw_info.to_json(), rng))
        publisher.undeclare()
    finally:
        session.close()
    elapsed = time.monotonic() - t0
    assert counts["ok"] + counts["error"] == N_PAYLOADS
    assert counts["ok"] > 0
    assert counts["error"] > 0
    assert service.proc.poll() is None, service.log()
    # A valid query still answers correctly.
    img = _small_scene(3)
    with GraspClient(connect=[service.endpoint]) as client:
        reply = client.plan("after", image=img)
    assert strip_timing(reply.raw["parts"]) == strip_timing(plan_grasp(img).to_dict()["parts"])
    print(f"{N_PAYLOADS} payloads in {elapsed:.1f} s: {counts}, error codes {codes}")
