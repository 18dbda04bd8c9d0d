"""Reconstructions: a registry of named methods turning event windows into images.

Every method returns one float32 ``(height, width)`` image in [0, 1] per window, or in a
recurrent network's colour mode (:mod:`evpr_dataset.vpr.colour`) an ``(height, width, 3)``
RGB image (:attr:`Reconstruction.channels` says which).

**The window contract.**  A window's image depends only on that window's events, plus, for
a recurrent network (FireNet, E2VID), the state warmed up over the preceding windows *of
the same window set*: the K windows before it (``warmup_windows = K``), or every window
of that set from the stream start (``warmup_windows = None``).  Events outside those
windows, and the other window sets, do not touch it; the same events make the same image
in any window set (warm-up aside).  So the window sets of an ensemble are members that
see the scene through their own windows, not one image read out at several times.
A method that breaks the contract says so with ``window_independent = False``
(:func:`reconstruction_info`, and every ``eval`` report); such a method is never a
default, and an ensemble over window sets built from one is warned about.

Three kinds, by the state they carry (which decides how :func:`reconstruct_windows` reads
the stream):

* :class:`WindowReconstruction` — the image depends on the window's events only
  (event-count and signed-polarity frames, time surfaces, ``highpass``: Scheerlinck's
  high-pass filter run over the window's events from a zero state, in
  :mod:`evpr_dataset.vpr.highpass`); only the place
  windows are read, those of every window set together in one pass over the stream
  (:func:`window_images`).
* :class:`RecurrentReconstruction` — a recurrent network stepped once per window
  (FireNet, :mod:`evpr_dataset.vpr.firenet`; E2VID, :mod:`evpr_dataset.vpr.e2vid`),
  either over every window of the set from the stream start (``warmup_windows = None``)
  or from a fresh state over the K windows before each place window; those warm-up
  sequences are independent, and a method may step several together
  (:meth:`RecurrentReconstruction.warmup_images`).
* :class:`StreamReconstruction` — a per-pixel filter over the whole stream
  (``highpass_stream``: the high-pass filter as Scheerlinck runs it, never reset); the
  image is the filter state at the window's last event, so every event up to the last
  place is read once, and window sets differ only in *when* they read the one filter
  out.  It breaks the contract (``window_independent = False``).

Methods are looked up by name (:func:`reconstruction_names`, :func:`make_reconstruction`);
each has a frozen config dataclass whose options are checked by name and type.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
import numpy.typing as npt

from evpr_dataset.errors import EvalError
from evpr_dataset.events import EventArray, SensorSize
from evpr_dataset.vpr._common import config_dict, stable_hash
from evpr_dataset.vpr.registry import Registry
from evpr_dataset.vpr.window_groups import iter_window_groups
from evpr_dataset.vpr.windows import (
    EventSource,
    K,
    WindowTable,
    iter_window_events,
    iter_windows,
)

FloatImage = npt.NDArray[np.float32]
"""A ``(height, width)`` float32 image in [0, 1] (``(height, width, 3)`` RGB in colour)."""

State = Any
"""Opaque recurrent state of a :class:`RecurrentReconstruction`."""


class Reconstruction(abc.ABC):
    """Base of all reconstruction methods.

    Args:
        config: the method's config dataclass (see :attr:`config_type`).
        sensor_size: ``(width, height)`` of the images to produce.

    """

    name: ClassVar[str]
    config_type: ClassVar[type[Any]]
    version: ClassVar[int] = 1
    """Bumped when a change alters the images, so cached images are recomputed."""
    window_independent: ClassVar[bool] = True
    """Whether the method keeps the window contract (see the module docstring): a window's
    image depends on that window's events (and a recurrent method's warm-up over the same
    window set) only.  False where state is shared across windows and window sets."""

    def __init__(self, config: Any, sensor_size: SensorSize) -> None:
        self.config = config
        self.sensor_size = (int(sensor_size[0]), int(sensor_size[1]))

    @property
    def channels(self) -> int:
        """Channels of the images: 1 (``(H, W)`` grey) or 3 (``(H, W, 3)`` RGB, colour)."""
        return 1

    def cache_key(self) -> dict[str, Any]:
        """Return what identifies this method's output (name, version, config)."""
        return {"name": self.name, "version": self.version, "config": config_dict(self.config)}

    def config_hash(self) -> str:
        """Short hash of :meth:`cache_key`."""
        return stable_hash(self.cache_key())


class WindowReconstruction(Reconstruction):
    """A method whose image depends only on the events of one window.

    :meth:`reconstruct` must start from nothing on every call: no state may carry from
    one window (or window set) to the next.
    """

    @abc.abstractmethod
    def reconstruct(self, events: EventArray) -> FloatImage:
        """Return the image of one window's events."""

    def reconstruct_spans(self, events: EventArray, spans: Sequence[tuple[int, int]]
                          ) -> list[FloatImage]:
        """Return the image of each window ``events[lo:hi]`` of ``spans`` (they may overlap).

        Each image must equal :meth:`reconstruct` of that slice alone.  A method whose
        work on overlapping windows can be shared overrides this (and
        :func:`window_images` then reads overlapping windows together); the default
        reconstructs each slice.
        """
        return [self.reconstruct(events[lo:hi]) for lo, hi in spans]


class StreamReconstruction(Reconstruction):
    """A filter fed with every event of the stream, read out at given times.

    Its image at a window depends on every event before it, whatever the window set, so
    it does not keep the window contract: the window sets of an ensemble built from it
    are one image read out at several times.
    """

    window_independent = False

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget all events seen."""

    @abc.abstractmethod
    def feed(self, events: EventArray) -> None:
        """Update the filter with the next events (sorted, after all earlier ones)."""

    @abc.abstractmethod
    def image(self, t_us: int) -> FloatImage:
        """Return the filter's image at time ``t_us`` (not before the last event fed)."""


class RecurrentReconstruction(Reconstruction):
    """A method stepped once per window with a carried state.

    The state is carried only along the windows of one window set (the K before the place
    window, or all of them from the stream start), and starts from :meth:`initial_state`
    for each warm-up sequence: :meth:`step` and :meth:`warmup_images` must keep nothing
    between calls outside the ``state`` they are given.
    """

    @property
    @abc.abstractmethod
    def warmup_windows(self) -> int | None:
        """K windows stepped before each place window, or None to run the whole stream."""

    @abc.abstractmethod
    def initial_state(self) -> State:
        """Return the state before the first window."""

    @abc.abstractmethod
    def step(self, events: EventArray, state: State) -> tuple[FloatImage, State]:
        """Consume one window; return its image and the new state."""

    @property
    def warmup_batch_size(self) -> int:
        """How many warm-up sequences :meth:`warmup_images` takes at once."""
        return 1

    def warmup_images(self, sequences: Sequence[Iterable[EventArray]],
                      tick: Callable[[int], None]) -> list[FloatImage]:
        """Step each sequence of windows from a fresh state; return each one's last image.

        The sequences of one call have the same length, so a method may step them
        together (FireNet batches them through its network); this default steps them one
        after the other.  ``tick`` is called with the number of windows stepped.
        """
        images = []
        for windows in sequences:
            state = self.initial_state()
            last: FloatImage | None = None
            for events in windows:
                last, state = self.step(events, state)
                tick(1)
            if last is not None:
                images.append(last)
        return images


# --- classical methods --------------------------------------------------------------------


def pixel_index(events: EventArray, width: int) -> npt.NDArray[np.int64]:
    """Return each event's flat pixel index, ``y * width + x`` (int64: no overflow)."""
    out: npt.NDArray[np.int64] = events["y"].astype(np.int64) * width + events["x"]
    return out


@dataclass(frozen=True)
class EventCountConfig:
    """Options of ``event_count``: per-pixel event counts, both polarities summed.

    Attributes:
        clip_count: counts above this are clipped (bursts; Fischer & Milford 2022 use 10).
        scale: ``"max"`` divides by the frame's largest clipped count, ``"clip"`` by
            ``clip_count`` (so brightness follows the event density).

    """

    clip_count: int = 10
    scale: Literal["max", "clip"] = "max"

    def __post_init__(self) -> None:
        if self.clip_count < 1:
            raise EvalError(f"event_count clip_count {self.clip_count} must be at least 1")


class EventCount(WindowReconstruction):
    """Event-count frame: events per pixel, clipped and scaled to [0, 1]."""

    name = "event_count"
    config_type = EventCountConfig

    def reconstruct(self, events: EventArray) -> FloatImage:
        """Count image of ``events``."""
        width, height = self.sensor_size
        cfg: EventCountConfig = self.config
        counts = np.bincount(pixel_index(events, width), minlength=width * height)
        img = np.minimum(counts[: width * height], cfg.clip_count).astype(np.float32)
        top = float(img.max()) if cfg.scale == "max" else float(cfg.clip_count)
        if top > 0:
            img /= top
        return img.reshape(height, width)


@dataclass(frozen=True)
class PolarityConfig:
    """Options of ``polarity``: ON minus OFF events per pixel, 0.5 = no net change.

    Attributes:
        clip_count: net counts are clipped to ±clip_count.
        scale: ``"max"`` maps the frame's largest |net count| to 0/1, ``"clip"`` maps
            ±clip_count to 0/1.

    """

    clip_count: int = 10
    scale: Literal["max", "clip"] = "max"

    def __post_init__(self) -> None:
        if self.clip_count < 1:
            raise EvalError(f"polarity clip_count {self.clip_count} must be at least 1")


class Polarity(WindowReconstruction):
    """Signed polarity frame: 0.5 + 0.5·(ON − OFF)/scale per pixel."""

    name = "polarity"
    config_type = PolarityConfig

    def reconstruct(self, events: EventArray) -> FloatImage:
        """Signed polarity image of ``events``."""
        width, height = self.sensor_size
        cfg: PolarityConfig = self.config
        sign = events["p"].astype(np.float64) * 2 - 1
        net = np.bincount(pixel_index(events, width), weights=sign, minlength=width * height)
        net = np.clip(net[: width * height], -cfg.clip_count, cfg.clip_count)
        top = float(np.abs(net).max()) if cfg.scale == "max" else float(cfg.clip_count)
        img = 0.5 + 0.5 * net / top if top > 0 else np.full(net.shape, 0.5)
        return img.astype(np.float32).reshape(height, width)


@dataclass(frozen=True)
class TimeSurfaceConfig:
    """Options of ``time_surface``: exponential decay from each pixel's last event.

    Attributes:
        decay_ms: decay constant τ in ms; None uses ``decay_fraction`` of the window span.
        decay_fraction: τ as a fraction of the window's span (last − first event), used
            when ``decay_ms`` is None (Joseph et al. use 0.1 of their 1 s bins).
        polarity: ``"both"``: exp(−Δt/τ); ``"signed"``: 0.5 ± 0.5·exp(−Δt/τ) by the last
            event's polarity.

    """

    decay_ms: float | None = None
    decay_fraction: float = 0.1
    polarity: Literal["both", "signed"] = "both"

    def __post_init__(self) -> None:
        if self.decay_ms is not None and not self.decay_ms > 0:
            raise EvalError(f"time_surface decay_ms {self.decay_ms} must be positive")
        if not self.decay_fraction > 0:
            raise EvalError(f"time_surface decay_fraction {self.decay_fraction} must be positive")


class TimeSurface(WindowReconstruction):
    """Time surface at the window's last event: exp(−(t_last − t_pixel)/τ)."""

    name = "time_surface"
    config_type = TimeSurfaceConfig

    def reconstruct(self, events: EventArray) -> FloatImage:
        """Time surface of ``events``."""
        width, height = self.sensor_size
        cfg: TimeSurfaceConfig = self.config
        background = 0.5 if cfg.polarity == "signed" else 0.0
        img = np.full(width * height, background, dtype=np.float64)
        if not events.size:
            return img.astype(np.float32).reshape(height, width)
        t = events["t"]
        t_ref = int(t[-1])
        if cfg.decay_ms is not None:
            tau_us = cfg.decay_ms * 1000.0
        else:
            tau_us = max(cfg.decay_fraction * float(t_ref - int(t[0])), 1.0)
        idx = pixel_index(events, width)
        # The last event per pixel: later events overwrite earlier ones in fancy assignment
        # only by accident of implementation, so pick them explicitly.
        rev = idx[::-1]
        uniq, first_in_rev = np.unique(rev, return_index=True)
        last = events.size - 1 - first_in_rev
        decay = np.exp(-(t_ref - t[last]).astype(np.float64) / tau_us)
        if cfg.polarity == "signed":
            sign = events["p"][last].astype(np.float64) * 2 - 1
            img[uniq] = 0.5 + 0.5 * sign * decay
        else:
            img[uniq] = decay
        return img.astype(np.float32).reshape(height, width)


# --- registry -----------------------------------------------------------------------------


def _highpass() -> type[Reconstruction]:
    from evpr_dataset.vpr.highpass import WindowHighPass

    return WindowHighPass


def _highpass_stream() -> type[Reconstruction]:
    from evpr_dataset.vpr.highpass import HighPassFilter

    return HighPassFilter


def _firenet() -> type[Reconstruction]:
    from evpr_dataset.vpr.firenet import FireNetReconstruction

    return FireNetReconstruction


def _e2vid() -> type[Reconstruction]:
    from evpr_dataset.vpr.e2vid import E2VidReconstruction

    return E2VidReconstruction


_REGISTRY: Registry[Reconstruction] = Registry("reconstruction", Reconstruction, {
    "highpass": _highpass,
    "highpass_stream": _highpass_stream,
    "event_count": lambda: EventCount,
    "polarity": lambda: Polarity,
    "time_surface": lambda: TimeSurface,
    "firenet": _firenet,
    "e2vid": _e2vid,
})


def reconstruction_names() -> list[str]:
    """Names of the registered reconstruction methods."""
    return _REGISTRY.names()


def reconstruction_class(name: str) -> type[Reconstruction]:
    """Return the class registered under ``name``.

    Raises:
        EvalConfigError: unknown name (the valid ones are listed).

    """
    return _REGISTRY.get(name)


def reconstruction_info(name: str) -> dict[str, Any]:
    """Return what the registry says of the method ``name``: its kind and the window contract.

    Returns:
        ``{"name", "kind", "window_independent", "state"}``: ``kind`` is ``"window"``,
        ``"recurrent"`` or ``"stream"``; ``window_independent`` whether a window's image
        depends only on its own events (and a recurrent warm-up over the same window set);
        ``state`` says in words what the image depends on.

    Raises:
        EvalConfigError: unknown name (the valid ones are listed).

    """
    cls = reconstruction_class(name)
    if issubclass(cls, WindowReconstruction):
        kind, state = "window", "the window's own events"
    elif issubclass(cls, RecurrentReconstruction):
        kind, state = "recurrent", ("the window's events and the network state warmed up "
                                    "over the preceding windows of the same window set "
                                    "(warmup_windows)")
    elif issubclass(cls, StreamReconstruction):
        kind, state = "stream", ("every event of the stream before the window's last: one "
                                 "filter shared by every window and window set")
    else:
        kind, state = "other", "not stated"
    independent = bool(cls.window_independent)
    if not independent and kind != "stream":
        state += "; shares state across window sets"
    return {"name": name, "kind": kind, "window_independent": independent, "state": state}


def shared_state_warning(name: str, window_sets: int) -> str | None:
    """Return the warning for an ensemble of ``window_sets`` members of ``name``, or None.

    None where the method keeps the window contract or there is only one window set.
    """
    if window_sets < 2 or reconstruction_class(name).window_independent:
        return None
    return (f"warning: reconstruction {name!r} shares its state across window sets, so the "
            f"{window_sets} window sets of the ensembles are not independent members (one "
            "image read out at several times); use a window-local method such as "
            "'highpass', 'event_count' or 'firenet'")


def make_reconstruction(
    name: str, config: Mapping[str, Any] | None = None, *, sensor_size: SensorSize
) -> Reconstruction:
    """Instantiate the method ``name`` with ``config`` (checked) for ``sensor_size``.

    Raises:
        EvalConfigError: unknown method, unknown option or bad option value.

    """
    return _REGISTRY.make(name, config, sensor_size)


def register_reconstruction(cls: type[Reconstruction]) -> None:
    """Add a method class to the registry under ``cls.name`` (plug-ins, tests)."""
    _REGISTRY.register(cls)


# --- driving a method over the windows of a stream ----------------------------------------

def reconstruct_windows(
    method: Reconstruction, source: EventSource, table: WindowTable, windows: Sequence[int],
    *, on_window: Callable[[int], None] | None = None,
) -> Iterator[tuple[int, FloatImage]]:
    """Yield ``(window, image)`` for each requested window, in increasing window order.

    Args:
        method: the reconstruction.
        source: the event stream the table was built from.
        table: its windows.
        windows: window indices (duplicates allowed, each is produced once).
        on_window: called with the number of windows processed (progress; a recurrent
            method also counts its warm-up windows).

    """
    wanted = sorted({int(w) for w in windows})
    if not wanted:
        return
    if wanted[0] < 0 or wanted[-1] >= len(table):
        raise EvalError(f"window index outside 0..{len(table) - 1} of {table.spec.name}")
    tick = on_window or (lambda n: None)
    if isinstance(method, WindowReconstruction):
        for w, image in window_images(method, source, [(table, w, w) for w in wanted]):
            yield w, image
            tick(1)
    elif isinstance(method, StreamReconstruction):
        yield from _stream(method, source, table, wanted, tick)
    elif isinstance(method, RecurrentReconstruction):
        yield from _recurrent(method, source, table, wanted, tick)
    else:
        raise EvalError(f"reconstruction {method.name!r} is of no known kind")


def window_images(
    method: WindowReconstruction, source: EventSource,
    targets: Iterable[tuple[WindowTable, int, K]],
) -> Iterator[tuple[K, FloatImage]]:
    """Reconstruct windows of any window sets of one stream in one pass over it.

    Args:
        method: a window-local reconstruction.
        source: the event stream the tables were built from.
        targets: ``(table, window, key)``; ``key`` is passed back.

    Yields:
        ``(key, image)`` in increasing order of the window's last event (for a method
        that overrides :meth:`~WindowReconstruction.reconstruct_spans`: per group of
        overlapping windows, :func:`~evpr_dataset.vpr.window_groups.iter_window_groups`);
        each image is
        ``method.reconstruct`` of exactly that window's events, as if it were read alone
        (:func:`~evpr_dataset.vpr.windows.iter_window_events`).

    """
    if type(method).reconstruct_spans is WindowReconstruction.reconstruct_spans:
        for key, events in iter_window_events(source, targets):
            yield key, method.reconstruct(events)
        return
    # The method shares work between overlapping windows (those of one place).
    for events, members in iter_window_groups(source, targets):
        images = method.reconstruct_spans(events, [(lo, hi) for _k, lo, hi in members])
        for (key, _lo, _hi), image in zip(members, images, strict=True):
            yield key, image


def _stream(
    method: StreamReconstruction, source: EventSource, table: WindowTable,
    wanted: list[int], tick: Callable[[int], None],
) -> Iterator[tuple[int, FloatImage]]:
    targets = [(int(table.stop[w]), int(table.t_last_us[w]), w) for w in wanted]
    done = 0
    for w, image in stream_images(method, source, targets):
        yield w, image
        tick(w + 1 - done)
        done = w + 1


def stream_images(
    method: StreamReconstruction, source: EventSource, targets: Sequence[tuple[int, int, Any]],
    *, batch_us: int = 200_000,
) -> Iterator[tuple[Any, FloatImage]]:
    """Read a stream filter out after given events, in one pass over the stream.

    Args:
        method: the filter (reset first).
        source: the event stream.
        targets: ``(stop, t_us, key)``: the image after the first ``stop`` events of the
            stream, read out at ``t_us``; ``key`` is passed back.  Windows of several sets
            can be mixed: the filter's state depends on the events fed, not on windows.
        batch_us: read size, µs.

    Yields:
        ``(key, image)`` in increasing ``stop`` order.

    """
    method.reset()
    order = sorted(targets, key=lambda x: (x[0], x[1]))
    if not order:
        return
    i = 0
    g = 0  # events fed so far
    for batch in source.iter_events(batch_us=batch_us):
        pos = 0
        while i < len(order) and order[i][0] <= g + batch.size:
            cut = order[i][0] - g
            if cut > pos:
                method.feed(batch[pos:cut])
            pos = max(pos, cut)
            g_now = g + pos
            while i < len(order) and order[i][0] <= g_now:
                yield order[i][2], method.image(order[i][1])
                i += 1
        if i >= len(order):
            return
        if pos < batch.size:
            method.feed(batch[pos:])
        g += batch.size
    if i < len(order):
        raise EvalError(
            f"the stream ended after {g} events, before event {order[i][0]}: it changed since "
            "its windows were indexed; delete the cache and run again"
        )


def _recurrent(
    method: RecurrentReconstruction, source: EventSource, table: WindowTable,
    wanted: list[int], tick: Callable[[int], None],
) -> Iterator[tuple[int, FloatImage]]:
    k = method.warmup_windows
    targets = set(wanted)
    if k is None:
        state = method.initial_state()
        for w, events in iter_windows(source, table, 0, wanted[-1]):
            image, state = method.step(events, state)
            tick(1)
            if w in targets:
                yield w, image
        return
    # Places whose warm-up sequences have the same length (all but those within K windows
    # of the stream start) go to the method together, a batch at a time; each sequence
    # reads its windows lazily, so memory holds one window (and one read batch) per
    # sequence.
    lengths = [min(target, k) + 1 for target in wanted]
    size = max(1, method.warmup_batch_size)
    i = 0
    while i < len(wanted):
        j = i + 1
        while j < len(wanted) and j - i < size and lengths[j] == lengths[i]:
            j += 1
        group = wanted[i:j]
        sequences = [(events for _w, events in iter_windows(source, table, target - n + 1,
                                                             target))
                     for target, n in zip(group, lengths[i:j], strict=True)]
        images = method.warmup_images(sequences, tick)
        if len(images) != len(group):
            raise EvalError(f"windows {group[0]}..{group[-1]} of {table.spec.name} could not "
                            "be read")
        yield from zip(group, images, strict=True)
        i = j
