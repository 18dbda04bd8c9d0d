"""The HTTP server: routes, the token, the origin and host checks, no file access."""

from __future__ import annotations

import http.client
import json
from typing import Any

import cv2
import numpy as np
import pytest

from evpr_dataset.annotation import AnnotationServer
from evpr_dataset.errors import AnnotationError
from evpr_dataset.groundtruth import read_landmarks
from tests.annotation.conftest import REFERENCE_OFFSET_US, Running
from tests.conftest import T0_US


def call(
    running: Running, method: str, path: str, *, token: bool = True,
    headers: dict[str, str] | None = None, body: Any = None, raw: bytes | None = None,
) -> tuple[int, dict[str, str], bytes]:
    # the timeout only guards against a hang (a loaded machine may be slow to answer)
    conn = http.client.HTTPConnection("127.0.0.1", running.server.port, timeout=120)
    hdrs = {"X-Evpr-Token": running.server.token} if token else {}
    if body is not None:
        raw = json.dumps(body).encode()
        hdrs["Content-Type"] = "application/json"
    hdrs.update(headers or {})
    try:
        conn.request(method, path, body=raw, headers=hdrs)
        res = conn.getresponse()
        return res.status, {k.lower(): v for k, v in res.getheaders()}, res.read()
    finally:
        conn.close()


def put(running: Running, base: int, query: list[Any], reference: list[Any],
        **kw: Any) -> tuple[int, dict[str, Any]]:
    status, _h, data = call(running, "PUT", "/api/landmarks",
                            body={"base_revision": base, "query": query, "reference": reference},
                            **kw)
    return status, json.loads(data)


def test_binds_to_loopback_only(running: Running) -> None:
    assert running.server._server.server_address[0] == "127.0.0.1"
    assert running.url.startswith(f"http://127.0.0.1:{running.server.port}/?token=")
    assert len(running.server.token) >= 40


def test_the_page_needs_the_token(running: Running) -> None:
    status, _h, body = call(running, "GET", "/", token=False)
    assert status == 403 and b"access token" in body
    status, _h, _b = call(running, "GET", "/?token=wrong", token=False)
    assert status == 403
    status, headers, body = call(running, "GET", f"/?token={running.server.token}", token=False)
    assert status == 200 and b"/static/app.js" in body
    assert "default-src 'none'" in headers["content-security-policy"]
    assert headers["cross-origin-resource-policy"] == "same-origin"
    assert headers["x-frame-options"] == "DENY"
    assert "access-control-allow-origin" not in headers


def test_the_api_needs_the_token_header(running: Running) -> None:
    for path in ["/api/setup", "/api/landmarks", "/api/frames?traverse=query",
                 f"/api/image?traverse=query&t_us={T0_US}", f"/api/match?t_us={T0_US}"]:
        assert call(running, "GET", path, token=False)[0] == 403, path
        wrong = {"X-Evpr-Token": "x" * 43}
        assert call(running, "GET", path, token=False, headers=wrong)[0] == 403, path
        in_query = f"{path}{'&' if '?' in path else '?'}token={running.server.token}"
        assert call(running, "GET", in_query, token=False)[0] == 403, path
        assert call(running, "GET", path)[0] == 200, path


def test_other_host_names_are_refused(running: Running) -> None:
    # A page on another site that rebinds its DNS name to 127.0.0.1 sends its own Host.
    status, _h, body = call(running, "GET", "/api/setup",
                            headers={"Host": f"attacker.example:{running.server.port}"})
    assert status == 421 and b"answers only" in body
    assert call(running, "GET", "/api/setup",
                headers={"Host": f"localhost:{running.server.port}"})[0] == 200


def test_writes_need_the_token_and_the_same_origin(running: Running) -> None:
    row = {"id": "L001", "t_us": T0_US + 500_000}
    assert put(running, 0, [row], [], token=False)[0] == 403
    status, body = put(running, 0, [row], [], headers={"Origin": "http://attacker.example"})
    assert status == 403 and "cross-origin" in body["error"]
    assert put(running, 0, [row], [], headers={"Sec-Fetch-Site": "cross-site"})[0] == 403
    assert not running.pair.query_landmarks.exists()
    origin = f"http://127.0.0.1:{running.server.port}"
    status, body = put(running, 0, [row], [], headers={"Origin": origin,
                                                     "Sec-Fetch-Site": "same-origin"})
    assert status == 200 and body["revision"] == 1
    assert read_landmarks(running.pair.query_landmarks).ids == ("L001",)


def test_no_cors_preflight_and_no_other_methods(running: Running) -> None:
    status, headers, _b = call(running, "OPTIONS", "/api/landmarks", headers={
        "Origin": "http://attacker.example", "Access-Control-Request-Method": "PUT"})
    assert status == 405 and "access-control-allow-origin" not in headers
    assert call(running, "POST", "/api/landmarks", body={})[0] == 405
    assert call(running, "DELETE", "/api/landmarks")[0] == 405


def test_no_file_outside_the_assets_is_served(running: Running) -> None:
    for path in [
        "/static/../server.py", "/static/%2e%2e/server.py", "/static/index.html/../../__init__.py",
        "/static/", "/etc/passwd", "/../../etc/passwd", "/api/../static/app.js",
        f"/{running.pair.query_landmarks}", f"/static/{running.pair.query}",
    ]:
        status, _h, body = call(running, "GET", path)
        assert status == 404, path
        assert b"import" not in body and b"root:" not in body


def test_assets_are_served_from_the_package(running: Running) -> None:
    status, headers, body = call(running, "GET", "/static/app.js", token=False)
    assert status == 200 and headers["content-type"].startswith("text/javascript")
    assert b"X-Evpr-Token" in body
    assert call(running, "GET", "/static/app.css", token=False)[0] == 200
    status, headers, body = call(running, "GET", "/static/pairing.js", token=False)
    assert status == 200 and headers["content-type"].startswith("text/javascript")
    assert b"EvprPairing" in body


def test_bad_image_requests(running: Running) -> None:
    for query in ["traverse=../../etc/passwd&t_us=0", "traverse=query&t_us=soon",
                  "traverse=query", "traverse=query&t_us=0&source=file:///etc/passwd"]:
        status, _h, body = call(running, "GET", f"/api/image?{query}")
        assert status == 400 and json.loads(body)["error"], query


def test_images_and_their_metadata(running: Running) -> None:
    q = running.bench.traverse("query")
    t = int(q.frame_times[2]) + 1
    status, headers, body = call(running, "GET", f"/api/image?traverse=query&t_us={t}")
    assert status == 200 and headers["content-type"] == "image/png"
    assert headers["x-evpr-source"] == "frame"
    assert int(headers["x-evpr-t-us"]) == int(q.frame_times[2])
    assert headers["x-evpr-frame-index"] == "2"
    img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.shape == (260, 346)
    t_ref = T0_US + REFERENCE_OFFSET_US + 500_000
    status, headers, _b = call(running, "GET", f"/api/image?traverse=reference&t_us={t_ref}")
    assert status == 200 and headers["x-evpr-source"] == "events"
    assert int(headers["x-evpr-events"]) > 0


def test_setup_frames_and_timeline(running: Running) -> None:
    bench = json.loads(call(running, "GET", "/api/setup")[2])
    assert bench["query"]["has_frames"] and not bench["reference"]["has_frames"]
    assert bench["query_file"] == "query.landmarks.csv"
    frames = json.loads(call(running, "GET", "/api/frames?traverse=query")[2])["t_us"]
    assert frames == running.bench.traverse("query").frame_times.tolist()
    tl = json.loads(call(running, "GET", "/api/timeline?traverse=reference")[2])
    assert len(tl["rates_hz"]) * tl["bin_us"] >= tl["end_us"] - tl["start_us"]
    assert [p["source"] for p in tl["stationary"]] == ["detected"]
    assert call(running, "GET", "/api/timeline?traverse=both")[0] == 400


def test_bad_writes(running: Running) -> None:
    assert call(running, "PUT", "/api/landmarks", raw=b"{}",
                headers={"Content-Type": "text/plain"})[0] == 415
    assert call(running, "PUT", "/api/landmarks", raw=b"{not json",
                headers={"Content-Type": "application/json"})[0] == 400
    assert call(running, "PUT", "/api/landmarks", body=[1, 2])[0] == 400
    assert call(running, "PUT", "/api/landmarks", body={"base_revision": "0", "query": [],
                                                        "reference": []})[0] == 400
    assert call(running, "PUT", "/api/landmarks", raw=b"x",
                headers={"Content-Type": "application/json",
                         "Content-Length": str(64 << 20)})[0] == 413
    assert call(running, "PUT", "/api/setup", body={})[0] == 404
    status, body = put(running, 0, [{"id": "L001", "t_us": 5}], [])
    assert status == 400 and "outside" in body["error"]
    assert not running.pair.query_landmarks.exists()


def test_two_writers_on_one_revision_conflict(running: Running) -> None:
    a = {"id": "L001", "t_us": T0_US + 500_000}
    b = {"id": "L002", "t_us": T0_US + 900_000}
    assert put(running, 0, [a], [])[0] == 200
    status, body = put(running, 0, [b], [])
    assert status == 409 and "another tab" in body["error"]
    assert body["current"]["revision"] == 1 and body["current"]["query"][0]["id"] == "L001"
    assert read_landmarks(running.pair.query_landmarks).ids == ("L001",)
    assert put(running, 1, [a, b], [])[0] == 200


def test_the_landmarks_carry_what_gt_check_finds(running: Running) -> None:
    r0 = T0_US + REFERENCE_OFFSET_US
    query = [{"id": "A", "t_us": T0_US + 500_000}, {"id": "B", "t_us": T0_US + 1_500_000}]
    status, body = put(running, 0, query, [{"id": "A", "t_us": r0 + 400_000}])
    assert status == 200 and [p["severity"] for p in body["problems"]] == ["warning"]
    # B before A in the reference: saved (200), and the error comes back with it.
    status, body = put(running, 1, query, [{"id": "B", "t_us": r0 + 100_000},
                                           {"id": "A", "t_us": r0 + 400_000}])
    assert status == 200 and body["revision"] == 2
    [err] = body["problems"]
    assert (err["severity"], err["traverse"], err["landmark_id"], err["related_ids"]) == (
        "error", "reference", "B", ["A"])
    assert "must be in the same order in both traverses" in err["text"]
    assert json.loads(call(running, "GET", "/api/landmarks")[2])["problems"] == [err]


def test_match_preview_endpoint(running: Running) -> None:
    r0 = T0_US + REFERENCE_OFFSET_US
    put(running, 0, [{"id": "A", "t_us": T0_US + 500_000}, {"id": "B", "t_us": T0_US + 1_500_000}],
        [{"id": "A", "t_us": r0 + 400_000}, {"id": "B", "t_us": r0 + 1_200_000}])
    m = json.loads(call(running, "GET", f"/api/match?t_us={T0_US + 1_000_000}")[2])
    assert (m["from_id"], m["to_id"]) == ("A", "B")
    assert r0 + 400_000 < m["reference_t_us"] < r0 + 1_200_000
    assert call(running, "GET", "/api/match?t_us=")[0] == 400


def test_a_port_in_use_is_a_clear_error(running: Running) -> None:
    with pytest.raises(AnnotationError, match=r"cannot listen on 127\.0\.0\.1"):
        AnnotationServer(running.bench, port=running.server.port)
    with pytest.raises(AnnotationError, match="not a TCP port"):
        AnnotationServer(running.bench, port=70_000)


def test_thumbnails_are_listed_and_served(running: Running) -> None:
    status, _h, data = call(running, "GET", "/api/thumbs?traverse=query")
    times = json.loads(data)["t_us"]
    assert status == 200 and len(times) == 4 and times[0] == T0_US
    status, _headers, png = call(running, "GET", "/api/thumb?traverse=query&i=1")
    assert status == 200 and png.startswith(b"\x89PNG")
    assert call(running, "GET", "/api/thumb?traverse=query&i=99")[0] == 400
    assert call(running, "GET", "/api/thumb?traverse=query&i=1", token=False)[0] == 403
