"""``evpr-dataset annotate``: the landmark workbench in the browser."""

from __future__ import annotations

import contextlib
import webbrowser
from pathlib import Path

import click

from evpr_dataset.annotation import AnnotationServer, ServerOptions, Traverse, Workbench
from evpr_dataset.annotation.index import has_index
from evpr_dataset.annotation.starting import StartState
from evpr_dataset.annotation.traverse import check_recording
from evpr_dataset.cli.params import RECORDING

_RECORDING = RECORDING
_LANDMARKS = click.Path(dir_okay=False, path_type=Path)


def default_landmarks_path(recording: Path) -> Path:
    """``<folder>/<stem>.landmarks.csv`` next to the recording."""
    return recording.with_name(f"{recording.stem}.landmarks.csv")


def _describe(traverse: Traverse, path: Path, existed: bool) -> str:
    d = traverse.describe()
    span = (d["end_us"] - d["start_us"]) / 1e6
    shows = f"{d['frames']:,} frames" if d["has_frames"] else "no frames: event images"
    state = "loaded" if existed else "new, written on the first mark"
    index = "built now, stored" if traverse.index.built else "loaded from"
    return (f"{traverse.role:9s} {d['name']}: {span:.1f} s, {shows}, {d['events']:,} events\n"
            f"{'':9s} landmarks {path} ({state})\n"
            f"{'':9s} index {index} {traverse.index.folder}")


@click.command("annotate")
@click.option("--query", "query_path", required=True, type=_RECORDING,
              help="Recording of the query traverse (.mcap).")
@click.option("--reference", "reference_path", required=True, type=_RECORDING,
              help="Recording of the reference traverse (.mcap).")
@click.option("--query-landmarks", type=_LANDMARKS, default=None,
              help="Landmark file of the query (.csv or .json); default: "
                   "QUERY_STEM.landmarks.csv next to the recording.")
@click.option("--reference-landmarks", type=_LANDMARKS, default=None,
              help="Landmark file of the reference; default: next to its recording.")
@click.option("--port", type=click.IntRange(0, 65535), default=0, show_default=True,
              help="Port on 127.0.0.1; 0 picks a free one.")
@click.option("--window-ms", type=click.FloatRange(min=0.1), default=30.0, show_default=True,
              help="Span of events drawn around the current time when there are no frames.")
@click.option("--step-ms", type=click.FloatRange(min=0.1), default=50.0, show_default=True,
              help="Arrow-key step in a traverse without frames.")
@click.option("--open", "open_browser", is_flag=True, help="Open the page in the web browser.")
@click.option("--log-requests", is_flag=True, help="Log every HTTP request to stderr.")
def annotate(
    query_path: Path,
    reference_path: Path,
    query_landmarks: Path | None,
    reference_landmarks: Path | None,
    port: int,
    window_ms: float,
    step_ms: float,
    open_browser: bool,
    log_requests: bool,
) -> None:
    """Mark the same landmarks in a query and a reference traverse, in the browser.

    Serves a page on 127.0.0.1 only (open the printed URL: it carries the access
    token) with both traverses side by side, their event-rate timelines, the landmark
    list and the interpolated match.  Every change is saved at once, atomically, to the
    two landmark files (one per traverse, the format `evpr-dataset gt` reads); existing
    files are loaded, and a file made for another recording is refused.  Ctrl+C stops.
    """
    files = {
        "query": query_landmarks or default_landmarks_path(query_path),
        "reference": reference_landmarks or default_landmarks_path(reference_path),
    }
    window_us = round(window_ms * 1000)
    paths = {"query": query_path, "reference": reference_path}
    options = ServerOptions(step_us=round(step_ms * 1000), log_requests=log_requests)
    # A recording without an index is indexed first (minutes on a long drive): the page is
    # served from the start then, and shows how far the indexing is.
    early = not all(has_index(p) for p in paths.values())
    with contextlib.ExitStack() as stack:
        starting = StartState() if early else None
        server: AnnotationServer | None = None
        if starting is not None:
            for role, path in paths.items():
                check_recording(path, role)
            server = stack.enter_context(AnnotationServer(None, port=port, options=options,
                                                          starting=starting))
            click.echo(f"open {server.url}")
            click.echo("indexing the recordings first (once; later starts take seconds): "
                       "the page shows how far it is")
        try:
            with server.serve_while() if server is not None else contextlib.nullcontext():
                opened: dict[str, Traverse] = {}
                for role, path in paths.items():
                    opened[role] = stack.enter_context(Traverse(
                        path, role=role, window_us=window_us,
                        on_progress=starting.reporter(role) if starting else None))
                    if starting is not None:
                        starting.finish(role)
                bench = Workbench(opened["query"], opened["reference"], files["query"],
                                  files["reference"])
        except KeyboardInterrupt:
            click.echo("stopped while indexing; nothing was written (the next start indexes "
                       "again)")
            return
        if server is None:
            server = stack.enter_context(AnnotationServer(bench, port=port, options=options))
        server.attach(bench)
        for role, traverse in opened.items():
            click.echo(_describe(traverse, files[role], bench.existed(role)))
        if starting is None:
            click.echo(f"open {server.url}")
        click.echo("every change is saved at once; Ctrl+C stops the server")
        if open_browser:
            webbrowser.open(server.url)
        with contextlib.suppress(KeyboardInterrupt):
            server.serve_forever()
        click.echo(f"stopped; landmarks are in {files['query']} and {files['reference']}")
