"""Trained models as versions in the database, and the loaded ones in memory.

A model version is a fitted method (NeatNet or a baseline) saved with `model.methods.save_method`
(plain data, loaded with `torch.load(weights_only=True)`: never unpickled), in a folder of its own
with any file it refers to (NeatNet's network checkpoint). The folder's files are also stored in
the database (`model_files`), so every host on the database can serve every version: a host loads
the version from its own model store if it was registered there, otherwise from the database copy.
The SHA-256 of the folder's files is recorded at registration and checked at every load, either
way, so a file changed afterwards is refused.
One version per study is active; `/predict` reads which on every request, so activating another
takes effect without a restart while requests already running finish on the version they started.
"""

from __future__ import annotations

import gc
import hashlib
import shutil
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cachetools import TTLCache
from sqlalchemy import bindparam, func, select, update
from sqlalchemy.orm import Session

from model.methods.base import get_method, load_method, save_method
from model.methods.neatnet_methods import NeatNetMethod
from server import crud
from server import models as m
from server.security import private_dir

if TYPE_CHECKING:
    from model.methods.base import Method


class CheckpointRefused(RuntimeError):
    """A checkpoint that is not what was registered, or not a weights-only TidySim file."""


METHOD_FILE = "method.pt"


def folder_sha256(folder: Path) -> str:
    """SHA-256 over the names and contents of the files of a model folder."""
    digest = hashlib.sha256()
    for path in sorted(p for p in folder.iterdir() if p.is_file()):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def load_verified(path: Path, expected_sha256: str | None = None, own_folder: bool = False) -> Method:
    """Load a saved method, refusing files that changed since registration or that need pickle.
    `own_folder`: the file is a version's, and a network file it names is the one beside it."""

    if not path.is_file():
        raise CheckpointRefused(f"checkpoint {path} does not exist")
    if expected_sha256 is not None and folder_sha256(path.parent) != expected_sha256:
        raise CheckpointRefused(f"model files in {path.parent} changed since registration (SHA-256 mismatch); refusing them")
    try:
        return _load_from_folder(path) if own_folder else load_method(path)
    except Exception as exc:  # every failure to load means: not a file we trust
        raise CheckpointRefused(f"checkpoint {path} is not a weights-only TidySim model file: {_reason(exc)}") from None


def _load_from_folder(path: Path) -> Method:
    """`load_method` for a version's folder: the network path recorded in the file is the
    registering host's, the file itself lies beside `path` (on any host)."""
    import torch  # noqa: PLC0415 torch only where a network runs

    blob = torch.load(path, weights_only=True)
    state = blob["state"]
    if isinstance(state, dict) and isinstance(state.get("checkpoint"), str):
        state = {**state, "checkpoint": str(path.parent / Path(state["checkpoint"]).name)}
    method = get_method(blob["method"], **blob["config"])
    method.load_state_dict(state)
    return method


def load_version(session: Session, row: m.ModelVersion | VersionRef) -> Method:
    """A version's method: from this host's model store if it was registered here, else from the
    database copy of its files (written to a temporary folder only while loading); both checked
    against the recorded SHA-256."""
    local = Path(row.checkpoint_path)
    if local.is_file():
        return load_verified(local, row.checkpoint_sha256, own_folder=True)
    files = session.execute(select(m.ModelFile.name, m.ModelFile.content).where(m.ModelFile.model_version_id == row.id)).all()
    if not files:
        raise CheckpointRefused(f"model version {row.version} has no files, neither on this host ({local}) nor in the database")
    with tempfile.TemporaryDirectory(prefix="tidysim-model-") as folder:
        for name, content in files:
            (Path(folder) / Path(name).name).write_bytes(content)  # a bare name: never a path elsewhere
        return load_verified(Path(folder) / METHOD_FILE, row.checkpoint_sha256, own_folder=True)


def _reason(exc: Exception) -> str:
    """The telling line of a load failure: torch's weights-only refusals start with advice and put
    what was refused ("Unsupported global: ...") further down."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    telling = [line for line in lines if "WeightsUnpickler error" in line or "Unsupported" in line]
    return ((telling or lines or [type(exc).__name__])[0])[:300]


def register_version(
    session: Session,
    study: m.Study,
    method_file: Path,
    store_dir: Path,
    metrics: dict[str, Any] | None = None,
    dataset_hash: str = "",
    activate: bool = False,
    scenes: list[str] | None = None,
) -> m.ModelVersion:
    """Verify a saved method, copy it (and any network checkpoint it names) into a folder of the
    model store, and record it as the study's next version."""

    method = load_verified(method_file)
    version = (session.scalar(select(func.max(m.ModelVersion.version)).where(m.ModelVersion.study_id == study.id)) or 0) + 1
    folder = store_dir / study.name / f"v{version}-{method.name}"
    private_dir(folder, exist_ok=False)  # 0700: the study's fitted weights
    if isinstance(method, NeatNetMethod) and method.checkpoint:  # its network lives in a file of its own
        network = folder / "network.pt"
        shutil.copyfile(method.checkpoint, network)
        method.checkpoint = str(network.resolve())
    stored = folder / METHOD_FILE
    save_method(method, stored)
    scenes = sorted(scenes or getattr(method, "scenes", {}) or [])
    row = m.ModelVersion(
        study_id=study.id,
        version=version,
        method=method.name,
        scenes=scenes,
        checkpoint_path=str(stored.resolve()),
        checkpoint_sha256=folder_sha256(folder),
        dataset_hash=dataset_hash,
        metrics=metrics or {},
    )
    session.add(row)
    session.flush()
    session.add_all(
        m.ModelFile(model_version_id=row.id, name=path.name, content=path.read_bytes())
        for path in sorted(folder.iterdir())
        if path.is_file()
    )
    if activate:
        activate_version(session, study, version)
    return row


def versions(session: Session, study: m.Study) -> list[m.ModelVersion]:
    return list(
        session.scalars(select(m.ModelVersion).where(m.ModelVersion.study_id == study.id).order_by(m.ModelVersion.version))
    )


def get_version(session: Session, study: m.Study, version: int) -> m.ModelVersion:
    row = session.scalar(select(m.ModelVersion).where(m.ModelVersion.study_id == study.id, m.ModelVersion.version == version))
    if row is None:
        raise crud.NotFound(f"study {study.name!r} has no model version {version}")
    return row


def activate_version(session: Session, study: m.Study, version: int) -> m.ModelVersion:
    row = get_version(session, study, version)
    load_version(session, row)  # never activate what will not load
    session.execute(update(m.ModelVersion).where(m.ModelVersion.study_id == study.id).values(active=False))
    session.execute(update(m.ModelVersion).where(m.ModelVersion.id == row.id).values(active=True))
    session.flush()
    session.refresh(row)
    return row


@dataclass(frozen=True)
class VersionRef:
    """The columns of a version that serving needs (read with one Core query per request)."""

    id: int
    version: int
    method: str
    checkpoint_path: str
    checkpoint_sha256: str
    scenes: tuple[str, ...] = ()  # the scenes it was fitted on


_REF_COLUMNS = (
    m.ModelVersion.id,
    m.ModelVersion.version,
    m.ModelVersion.method,
    m.ModelVersion.checkpoint_path,
    m.ModelVersion.checkpoint_sha256,
    m.ModelVersion.scenes,
)
# Built once: constructing and compiling the statement cost more than running it.
_ACTIVE_REF = select(*_REF_COLUMNS).where(m.ModelVersion.study_id == bindparam("study_id"), m.ModelVersion.active.is_(True))
_NEWEST_REF_OF_METHOD = (
    select(*_REF_COLUMNS)
    .where(m.ModelVersion.study_id == bindparam("study_id"), m.ModelVersion.method == bindparam("method"))
    .order_by(m.ModelVersion.active.desc(), m.ModelVersion.version.desc())
)


def resolve_ref(session: Session, study_id: int, study_name: str, method: str | None) -> VersionRef:
    """The study's active version, or, when a method is named, the newest version of that method
    (the active one if it is of that method). Core rows, no ORM objects: the prediction service's
    hot path."""
    connection = session.connection()
    if method is None:
        row = connection.execute(_ACTIVE_REF, {"study_id": study_id}).first()
        if row is None:
            raise crud.NotFound(f"study {study_name!r} has no active model; run `tidysim models activate`")
        return VersionRef(*row[:-1], tuple(row[-1] or ()))
    row = connection.execute(_NEWEST_REF_OF_METHOD, {"study_id": study_id, "method": method}).first()
    if row is None:
        raise crud.NotFound(f"study {study_name!r} has no fitted {method!r} model; run `tidysim models fit --method {method!r}`")
    return VersionRef(*row[:-1], tuple(row[-1] or ()))


def resolve(session: Session, study: m.Study, method: str | None) -> m.ModelVersion:
    """As `resolve_ref`, as the ORM row."""
    return session.get_one(m.ModelVersion, resolve_ref(session, study.id, study.name, method).id)


def freeze_long_lived() -> None:
    """Exempt what is alive now (imported modules, loaded models: ~400k objects) from the garbage
    collector's full passes. Each such pass walked them all, 140-190 ms with the GIL held, several
    times a minute under load: the whole tail of the prediction latency."""
    gc.collect()
    gc.freeze()


STUDY_CACHE_SECONDS = 2.0  # a study's scene list can change (PATCH, before anyone enrols): re-read soon
STUDY_CACHE_SIZE = 1024  # studies whose id and pinned scenes are kept


class LoadedModels:
    """Loaded methods by version id. Loading happens once per version; a swap never waits.
    `sessions` (a session factory) reads the files of versions registered on another host."""

    def __init__(self, sessions: Any = None, torch_threads: int | None = 1) -> None:
        self._sessions = sessions
        self._methods: dict[int, Method] = {}
        self._lock = threading.Lock()
        # Requests run in parallel threads, each a tiny graph: one intra-op thread per request is
        # much faster than several threads fighting over two cores (measured: 94 ms -> 14 ms).
        self._torch_threads = torch_threads
        # Per-app (so per-database) caches of the prediction service (server/predict.py), used by
        # its one thread only: a study's id and pinned scenes for STUDY_CACHE_SECONDS, and parsed
        # scene definitions by pk (rows never change).
        self.studies: TTLCache[str, Any] = TTLCache(maxsize=STUDY_CACHE_SIZE, ttl=STUDY_CACHE_SECONDS)
        self.scenes: dict[int, Any] = {}

    def get(self, row: m.ModelVersion | VersionRef) -> Method:
        method = self._methods.get(row.id)
        if method is None:
            with self._lock:
                method = self._methods.get(row.id)
                if method is None:
                    if self._torch_threads:
                        import torch  # noqa: PLC0415 torch only where a network runs

                        torch.set_num_threads(self._torch_threads)
                    method = self._load(row)
                    self._methods[row.id] = method
                    freeze_long_lived()
        return method

    def _load(self, row: m.ModelVersion | VersionRef) -> Method:
        if self._sessions is None:
            return load_verified(Path(row.checkpoint_path), row.checkpoint_sha256, own_folder=True)
        with self._sessions() as session:
            return load_version(session, row)
