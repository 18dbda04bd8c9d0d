"""The first start: the server answers while the recordings are indexed, and says how far."""

from __future__ import annotations

import http.client
import json
from pathlib import Path

import pytest

from evpr_dataset.annotation import AnnotationServer, Traverse, Workbench
from evpr_dataset.annotation.index import has_index, index_folder
from evpr_dataset.annotation.starting import StartState
from tests.annotation.conftest import HANG_GUARD_MS, Pair


def _get(server: AnnotationServer, path: str) -> tuple[int, dict[str, object]]:
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=120)
    try:
        conn.request("GET", path, headers={"X-Evpr-Token": server.token})
        res = conn.getresponse()
        return res.status, json.loads(res.read())
    finally:
        conn.close()


def test_the_indexing_reports_how_far_it_is(pair: Pair) -> None:
    state = StartState()
    seen: list[dict[str, object]] = []
    report = state.reporter("query")

    def spy(desc: str, done: float, total: float) -> None:
        report(desc, done, total)
        seen.append(state.snapshot())

    assert not has_index(pair.query)
    with Traverse(pair.query, role="query", on_progress=spy):
        pass
    assert has_index(pair.query) and index_folder(pair.query).is_dir()
    tasks = [t for s in seen for t in s["tasks"]]  # type: ignore[attr-defined]
    assert any("frames" in t["what"] for t in tasks) and any("events" in t["what"] for t in tasks)
    fractions = [t["fraction"] for t in tasks if t["fraction"] is not None]
    assert fractions and all(0.0 <= f <= 1.0 for f in fractions)
    state.finish("query")
    assert state.snapshot()["tasks"] == [{"role": "query", "what": "the query is ready",
                                          "done": 1.0, "total": 1.0, "fraction": 1.0}]


def test_the_api_answers_503_with_the_progress_until_the_workbench_is_attached(
        pair: Pair) -> None:
    state = StartState()
    state.reporter("reference")("indexing the reference's events (r.mcap), once", 25, 100)
    with AnnotationServer(None, starting=state) as server:
        server.start()
        status, body = _get(server, "/api/setup")
        assert status == 503
        assert "being indexed" in str(body["error"])
        assert body["starting"]["tasks"][0]["fraction"] == 0.25  # type: ignore[index]
        status, body = _get(server, "/api/landmarks")
        assert status == 503
        with Traverse(pair.query, role="query") as q, \
                Traverse(pair.reference, role="reference") as r:
            server.attach(Workbench(q, r, pair.query_landmarks, pair.reference_landmarks))
            status, body = _get(server, "/api/setup")
            assert status == 200 and body["query"]["role"] == "query"  # type: ignore[index]


@pytest.mark.slow
def test_the_page_shows_the_progress_then_opens(browser: object, pair: Pair) -> None:
    pytest.importorskip("playwright.sync_api")
    from playwright.sync_api import expect

    state = StartState()
    state.reporter("query")("indexing the query's frames (query.mcap), once", 40, 100)
    with AnnotationServer(None, starting=state) as server:
        server.start()
        page = browser.new_page()  # type: ignore[attr-defined]
        page.goto(server.url)
        banner = page.locator("#banner")
        expect(banner).to_contain_text("Indexing the recordings, once")
        expect(banner).to_contain_text("query's frames (query.mcap), once: 40 %")
        state.reporter("query")("indexing the query's events (query.mcap), once", 3, 4)
        expect(banner).to_contain_text("events (query.mcap), once: 75 %")
        with Traverse(pair.query, role="query") as q, \
                Traverse(pair.reference, role="reference") as r:
            server.attach(Workbench(q, r, pair.query_landmarks, pair.reference_landmarks))
            page.wait_for_selector("body[data-ready='1']", timeout=HANG_GUARD_MS)
            expect(banner).to_be_hidden()
            expect(page.locator("body")).to_have_attribute("data-starting", "0")


def test_the_cli_serves_before_indexing(pair: Pair, monkeypatch: pytest.MonkeyPatch) -> None:
    from click.testing import CliRunner

    from evpr_dataset.cli import cli

    order: list[str] = []
    real = Traverse.__init__

    def spy(self: Traverse, path: Path, **kw: object) -> None:
        order.append("index" if not has_index(Path(path)) else "load")
        real(self, path, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(Traverse, "__init__", spy)
    monkeypatch.setattr(AnnotationServer, "serve_forever", lambda self: None)
    args = ["annotate", "--query", str(pair.query), "--reference", str(pair.reference)]
    first = CliRunner().invoke(cli, args)
    assert first.exit_code == 0, first.output
    lines = first.output.splitlines()
    opened = next(i for i, ln in enumerate(lines) if ln.startswith("open http://127.0.0.1:"))
    built = next(i for i, ln in enumerate(lines) if "index built now" in ln)
    assert opened < built and "the page shows how far" in lines[opened + 1]
    assert order == ["index", "index"]
    second = CliRunner().invoke(cli, args)
    assert second.exit_code == 0, second.output
    assert "indexing the recordings first" not in second.output
    lines = second.output.splitlines()
    opened = next(i for i, ln in enumerate(lines) if ln.startswith("open http://127.0.0.1:"))
    assert "index loaded from" in second.output and opened == len(lines) - 3
