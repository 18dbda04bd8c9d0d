"""The annotation state shared by every open tab: landmarks, revisions, autosave.

Every change the page makes is a whole new set of landmarks for both traverses together
with the revision it was based on.  A change based on an older revision than the
current one (another tab saved in between) is refused with :class:`ConflictError`
instead of overwriting that tab's work, and so is a change to a file that another
program rewrote on disk.  Accepted changes are validated and written at once with an
atomic rename, so the files on disk always hold the last accepted state, whole.

Each file on its own must stay valid: a change that breaks a rule of the landmark format
(two landmarks at one time, a duplicated id) is refused and nothing is saved.  The pair
is checked too, by the checks ``evpr-dataset gt check`` runs on two files, and every
snapshot carries what they find (``problems``), so the page shows the same messages on
the rows concerned.  A pair in a different order in the two traverses is *saved and
flagged*, not refused: the crossing says only that one of two pairs is wrong, not which
one — the new mark may be right and an older pair wrong — so refusing would throw away a
mark that may be the good one, or force the older pair to be undone first; and files
that already cross (edited by hand) must still open and be mended here.  It is never
silent: the rows and the save badge show the error until it is fixed, and ``gt check``
and ``gt interpolate`` refuse the files with the same message.
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evpr_dataset.annotation import landmarks_io as lio
from evpr_dataset.annotation.traverse import Traverse
from evpr_dataset.errors import AnnotationError

ROLES = ("query", "reference")


class ConflictError(AnnotationError):
    """A change was based on an old revision, or a landmark file changed on disk.

    :attr:`current` is the state the change would have overwritten (what the page
    should show instead).
    """

    def __init__(self, message: str, current: dict[str, Any]) -> None:
        super().__init__(message)
        self.current = current


def _digest(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except FileNotFoundError:
        return None


@dataclass
class _Side:
    traverse: Traverse
    path: Path
    identity: lio.RecordingIdentity
    file: lio.LandmarkFile
    existed: bool
    disk_digest: str | None


class Workbench:
    """The landmarks of a query and a reference traverse, saved on every change.

    Args:
        query: the query traverse.
        reference: the reference traverse.
        query_landmarks: landmark file of the query (read if it exists, else created on
            the first change).
        reference_landmarks: landmark file of the reference.

    Raises:
        AnnotationError: a landmark file is invalid (naming the row), belongs to another
            recording, or both traverses were given the same file.

    """

    def __init__(
        self,
        query: Traverse,
        reference: Traverse,
        query_landmarks: Path,
        reference_landmarks: Path,
    ) -> None:
        paths = {"query": Path(query_landmarks), "reference": Path(reference_landmarks)}
        if paths["query"].resolve() == paths["reference"].resolve():
            raise AnnotationError(
                f"the query and the reference need a landmark file each, both were given "
                f"{paths['query']}; a landmark file belongs to one traverse"
            )
        self._lock = threading.Lock()
        self.revision = 0
        self._sides: dict[str, _Side] = {}
        for role, traverse in (("query", query), ("reference", reference)):
            path = paths[role]
            digest = _digest(path)
            lf, identity, existed = lio.load_or_create(path, traverse.path, role)
            self._sides[role] = _Side(traverse, path, identity, lf, existed, digest)
        self._problems = self._check()
        # From the traverse's stored index: detection reads every event, once per recording.
        self._detected = {role: side.traverse.detected_stationary()
                          for role, side in self._sides.items()}

    # --- reading --------------------------------------------------------------------

    def traverse(self, role: str) -> Traverse:
        """Return the ``query`` or ``reference`` traverse."""
        return self._side(role).traverse

    def landmark_file(self, role: str) -> lio.LandmarkFile:
        """Return the current (last saved) landmark file of ``role``."""
        with self._lock:
            return self._side(role).file

    def detected_stationary(self, role: str) -> tuple[lio.StationaryPeriod, ...]:
        """Return the stationary periods detected in the recording of ``role`` at start."""
        self._side(role)
        return self._detected[role][0]

    def detection_note(self, role: str) -> str:
        """Return why no stationary periods could be detected for ``role`` ('' if they could)."""
        self._side(role)
        return self._detected[role][1]

    def existed(self, role: str) -> bool:
        """Return whether the landmark file of ``role`` existed when the workbench started."""
        return self._side(role).existed

    def landmarks_path(self, role: str) -> Path:
        """Where the landmarks of ``role`` are saved."""
        return self._side(role).path

    def _side(self, role: str) -> _Side:
        side = self._sides.get(role)
        if side is None:
            raise AnnotationError(f"unknown traverse {role!r}; use query or reference")
        return side

    def _check(self) -> list[dict[str, Any]]:
        problems = lio.pair_check(self._sides["query"].file, self._sides["reference"].file)
        return lio.problem_rows(problems, {side.file.source: role
                                           for role, side in self._sides.items()})

    def problems(self) -> list[dict[str, Any]]:
        """Return what ``gt check`` finds in the pair as saved (:func:`landmarks_io.pair_check`)."""
        with self._lock:
            return list(self._problems)

    def _snapshot(self) -> dict[str, Any]:
        out: dict[str, Any] = {"revision": self.revision}
        for role, side in self._sides.items():
            out[role] = lio.rows_of(side.file)
            out[f"{role}_file"] = side.path.name
            out[f"{role}_saved"] = side.disk_digest is not None
            out[f"{role}_meta"] = lio.meta_of(side.file)
            out[f"{role}_folder"] = str(side.path.resolve().parent)
        out["problems"] = self._problems
        return out

    def snapshot(self) -> dict[str, Any]:
        """Return the landmarks of both traverses and their revision, JSON-ready."""
        with self._lock:
            return self._snapshot()

    # --- writing --------------------------------------------------------------------

    def update(self, base_revision: int, rows: dict[str, Any],
               meta: dict[str, Any] | None = None) -> dict[str, Any]:
        """Replace the landmarks with ``rows`` (both traverses) and save them.

        Args:
            base_revision: the revision the page's rows were edited from.
            rows: ``{"query": [...], "reference": [...]}``, each row
                ``{"id", "t_us", "label", "note"}``.
            meta: the header fields to change, per traverse (``{"query": {"traverse",
                "annotator", "stationary"}}``, any of them; :func:`landmarks_io.parse_meta`).

        Returns:
            the new snapshot (revision incremented when anything changed); its
            ``problems`` list what ``gt check`` finds in the pair, errors included — a
            pair in a different order in the two traverses is saved and listed there.

        Raises:
            ConflictError: ``base_revision`` is not the current one, or a file was changed
                on disk by something else since it was read or written here.
            AnnotationError: the rows are malformed or break a rule of the landmark format
                (nothing is saved then).

        """
        with self._lock:
            if base_revision != self.revision:
                raise ConflictError(
                    f"the landmarks were changed in another tab (revision {self.revision}, "
                    f"this change was made on revision {base_revision}); the latest landmarks "
                    "are shown again — make the change once more",
                    self._snapshot(),
                )
            missing = [r for r in ROLES if r not in rows]
            if missing:
                raise AnnotationError(f"the change lacks the rows of {', '.join(missing)}")
            new = {role: lio.parse_rows(rows[role], role) for role in ROLES}
            heads = {role: lio.parse_meta((meta or {}).get(role), role, self._sides[role].file)
                     for role in ROLES}
            changed = [r for r in ROLES if new[r] != self._sides[r].file.landmarks
                       or heads[r] != self._sides[r].file.replace(landmarks=heads[r].landmarks)]
            if not changed:
                return self._snapshot()
            for role in changed:
                side = self._sides[role]
                if _digest(side.path) != side.disk_digest:
                    raise ConflictError(
                        f"{side.path} was changed on disk by another program since it was "
                        "read; nothing was saved — restart `evpr-dataset annotate` to load it",
                        self._snapshot(),
                    )
            # Validate both before writing either, so a bad row never saves half a change.
            for role in changed:
                side = self._sides[role]
                candidate = heads[role].replace(landmarks=new[role], source=str(side.path))
                try:
                    lio.validate_landmarks(candidate, recording=side.identity)
                except AnnotationError as exc:
                    raise AnnotationError(f"{role} landmarks: {exc}") from exc
            for role in changed:
                side = self._sides[role]
                side.file = lio.save(heads[role], new[role], side.path, side.identity)
                side.disk_digest = _digest(side.path)
            self.revision += 1
            # Saved even when the pair now has errors (see the module notes): the snapshot
            # carries them, and the page shows them on the rows at once.
            self._problems = self._check()
            return self._snapshot()
