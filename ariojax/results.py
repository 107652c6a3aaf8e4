"""Episode tables on disk: atomic Parquet chunks, resumable chunk sets, and their manifest.

A sweep (or a parameter search) writes one Parquet file per chunk of episodes. A chunk file appears
atomically (written to a temporary name with page checksums, fsynced, renamed, the directory
fsynced), so a run killed mid-chunk (or a power loss) leaves no partial file and loses at most the
chunk in flight; rerunning the same command skips every chunk on disk that passes the resume check
(:func:`chunk_done`: it reads whole, every page checksum holds, its schema is the run's, its row
count the expected one; a chunk that fails is moved aside to ``*.bad`` and redone).

The manifest pins the run's configuration and the code that made it (:func:`code_versions`: the
package versions and the project's git revision where there is one): resuming into a directory made
by another configuration is an error, and so is resuming with other code versions unless the caller
allows it (``allow_version_change``; every such resume is recorded under ``resumes``). The first
chunk of each chunk set records its schema there. Chunk set names are limited to ``[A-Za-z0-9_-]``
(:func:`check_name`), so a chunk file never lands outside ``chunks/``. A run directory is locked
(``.lock``, an OS file lock released when the process ends, however it ends) from
:func:`open_run_dir` to :func:`release_run_dir`: a second process is refused.

A run directory may also be a URI of any pyarrow filesystem (``s3://bucket/run``, ``gs://...``,
``hdfs://...``, ``file:///shared/run``; :func:`run_path` gives a :class:`UriPath` for it): the same
files, written through ``pyarrow.fs`` (a chunk is written to a temporary name and moved into place;
object stores make each object appear whole), with no OS lock (one run per URI is the caller's rule).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import subprocess
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from filelock import FileLock, Timeout

MANIFEST = "manifest.json"
LOCK = ".lock"
NAME_RE = re.compile(r"[A-Za-z0-9_-]+")
VERSIONED = ("ariojax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "pyarrow")  # packages whose
# versions a manifest records and a resume compares (with the git revision)

_LOCKS: dict[Path, FileLock] = {}
_URI_RE = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


def is_uri(path) -> bool:
    """A URI with a scheme (s3://, gs://, hdfs://, file://, ...), as opposed to a local path."""
    return isinstance(path, UriPath) or (isinstance(path, str) and bool(_URI_RE.match(path)))


class UriPath:
    """A path on a pyarrow filesystem, named by a URI, with the few ``pathlib`` operations run directories
    use (``/``, name, parent, with_name, exists, is_dir, mkdir, read_text, write_text, glob)."""

    def __init__(self, uri: str, _fs=None, _path: str | None = None):
        import pyarrow.fs as pafs
        if _fs is None:
            try:
                _fs, _path = pafs.FileSystem.from_uri(uri)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError, OSError) as e:
                raise ValueError(f"--out {uri}: not a pyarrow filesystem URI ({e})") from None
        self.uri, self.fs, self.path = uri.rstrip("/"), _fs, _path.rstrip("/")

    def _child(self, name: str) -> "UriPath":
        return UriPath(f"{self.uri}/{name}", self.fs, f"{self.path}/{name}")

    def __truediv__(self, name) -> "UriPath":
        out = self
        for part in str(name).split("/"):
            out = out._child(part)
        return out

    @property
    def name(self) -> str:
        return self.path.rsplit("/", 1)[-1]

    @property
    def parent(self) -> "UriPath":
        return UriPath(self.uri.rsplit("/", 1)[0], self.fs, self.path.rsplit("/", 1)[0])

    def with_name(self, name: str) -> "UriPath":
        return self.parent / name

    def resolve(self) -> "UriPath":
        return self

    def _type(self):
        return self.fs.get_file_info(self.path).type

    def exists(self) -> bool:
        import pyarrow.fs as pafs
        return self._type() != pafs.FileType.NotFound

    def is_dir(self) -> bool:
        import pyarrow.fs as pafs
        return self._type() == pafs.FileType.Directory

    def mkdir(self, parents: bool = False, exist_ok: bool = False) -> None:
        self.fs.create_dir(self.path, recursive=True)

    def read_text(self) -> str:
        with self.fs.open_input_stream(self.path) as f:
            return f.read().decode()

    def write_text(self, text: str) -> None:
        with self.fs.open_output_stream(self.path) as f:
            f.write(text.encode())

    def glob(self, pattern: str) -> list["UriPath"]:
        import fnmatch

        import pyarrow.fs as pafs
        infos = self.fs.get_file_info(pafs.FileSelector(self.path, allow_not_found=True))
        return sorted((self / i.base_name for i in infos if fnmatch.fnmatch(i.base_name, pattern)), key=str)

    def __str__(self) -> str:
        return self.uri

    def __repr__(self) -> str:
        return f"UriPath({self.uri!r})"

    def __eq__(self, other) -> bool:
        return isinstance(other, UriPath) and other.uri == self.uri

    def __hash__(self) -> int:
        return hash(self.uri)


def run_path(out) -> "Path | UriPath":
    """A run directory (or a file in one) given as a local path or a pyarrow filesystem URI (:class:`UriPath`)."""
    if isinstance(out, UriPath):
        return out
    return UriPath(out) if is_uri(str(out)) else Path(out)


def _pa_args(path) -> tuple[str, dict]:
    """(path, keyword arguments) for pyarrow's readers and writers."""
    if isinstance(path, UriPath):
        return path.path, {"filesystem": path.fs}
    return str(path), {}


def _move(a, b) -> None:
    if isinstance(a, UriPath):
        a.fs.move(a.path, b.path)
    else:
        os.replace(a, b)


def check_name(name: str, what: str = "chunk set") -> str:
    """``name`` if it is non-empty and only ``[A-Za-z0-9_-]``, else ValueError naming ``what``."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise ValueError(f"{what} name {name!r}: only letters, digits, '_' and '-' are allowed")
    return name


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path, write: Callable[[Path], None]) -> None:
    """``write(tmp)`` to a temporary name beside ``path``, fsync it, rename it over ``path``, fsync the directory
    (a :class:`UriPath`: written, then moved into place)."""
    if isinstance(path, UriPath):
        tmp = path.with_name(path.name + ".tmp")
        write(tmp)
        _move(tmp, path)
        return
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _write_json(path: Path, obj: Any) -> None:
    write_atomic(path, lambda tmp: tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str)))


def _git_revision(root: Path) -> dict | None:
    """{"revision", "dirty"} of the git work tree whose top is ``root``, else None (no git, not a checkout)."""
    def git(*args):
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
    try:
        top = git("rev-parse", "--show-toplevel")
        if top.returncode != 0 or Path(top.stdout.strip()).resolve() != root.resolve():
            return None
        rev = git("rev-parse", "HEAD")
        if rev.returncode != 0:
            return None
        dirty = git("status", "--porcelain", "--untracked-files=no")
        return {"revision": rev.stdout.strip(), "dirty": bool(dirty.stdout.strip()) if dirty.returncode == 0 else None}
    except (OSError, subprocess.SubprocessError):
        return None


@functools.lru_cache(maxsize=1)
def code_versions() -> dict:
    """The code a run is made with, taken once a process: {package: version or None for VERSIONED,
    "git": {"revision", "dirty"} of the project's checkout, or None when installed from a wheel}."""
    from importlib import metadata
    out: dict[str, Any] = {}
    for name in VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    out["git"] = _git_revision(Path(__file__).resolve().parents[1])
    return out


def _comparable(versions: Mapping[str, Any] | None) -> dict:
    """What a resume compares: the package versions and the git revision (a dirty tree is only recorded)."""
    if not versions:
        return {}
    git = versions.get("git") or {}
    return {**{k: versions.get(k) for k in VERSIONED}, "git revision": git.get("revision")}


def version_changes(old: Mapping[str, Any] | None, new: Mapping[str, Any]) -> list[str]:
    """``'name: old -> new'`` for each compared version that differs (every one when ``old`` is unknown)."""
    a, b = _comparable(old), _comparable(new)
    if not a:
        return ["versions: not recorded (a run directory from before they were) -> "
                + ", ".join(f"{k} {v}" for k, v in b.items())]
    return [f"{k}: {a.get(k)} -> {b.get(k)}" for k in b if a.get(k) != b.get(k)]


def config_digest(config: Mapping[str, Any]) -> str:
    """Stable short hash of a JSON-serialisable configuration."""
    blob = json.dumps(config, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def read_manifest(out: str | Path) -> dict | None:
    """The manifest of a run directory, or None when there is none yet."""
    path = run_path(out) / MANIFEST
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: unreadable manifest ({e}); remove the directory or pick another --out") from None


def _lock(out: Path) -> None:
    """Take the run directory's lock for this process (re-entrant), or ValueError when another holds it."""
    key = out.resolve()
    if key in _LOCKS:
        return
    lock = FileLock(str(out / LOCK), timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise ValueError(f"{out}: in use by another process (its lock {out / LOCK} is held); wait for that run "
                         "to end or pick another --out") from None
    _LOCKS[key] = lock


def release_run_dir(out: str | Path) -> None:
    """Release the lock :func:`open_run_dir` took (no-op when this process holds none, or for a URI)."""
    if is_uri(out):
        return
    lock = _LOCKS.pop(Path(out).resolve(), None)
    if lock is not None:
        lock.release()


def open_run_dir(out: str | Path, config: Mapping[str, Any], allow_version_change: bool = False,
                 log: Callable[[str], None] = print) -> Path:
    """Create ``out`` (or reopen it for resuming) and lock it; raise if it holds another configuration's
    run, or a run of other code versions (:func:`code_versions`) unless ``allow_version_change``. A URI
    (a pyarrow filesystem) is not locked."""
    out = run_path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    if not isinstance(out, UriPath):
        _lock(out)
    path = out / MANIFEST
    digest = config_digest(config)
    versions = code_versions()
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: unreadable manifest ({e}); remove the directory or pick another --out") from None
        if old.get("digest") != digest:
            diff = sorted(k for k in set(old.get("config", {})) | set(config)
                          if old.get("config", {}).get(k) != json.loads(json.dumps(config, default=str)).get(k))
            raise ValueError(f"{out}: holds a run with another configuration (differs in {diff}); "
                             "use a fresh --out directory to start a new run")
        changes = version_changes(old.get("versions"), versions)
        if changes:
            if not allow_version_change:
                raise ValueError(f"{out}: was begun with other code versions ({'; '.join(changes)}); resuming "
                                 "would mix their rows in one table. Use a fresh --out, or pass "
                                 "--allow-version-change to resume anyway (recorded in the manifest)")
            log(f"{out}: resuming with other code versions ({'; '.join(changes)}), as allowed")
            old.setdefault("resumes", []).append({"versions": versions, "unix_time": time.time()})
            _write_json(path, old)
    else:
        _write_json(path, {"digest": digest, "config": config, "versions": versions, "schemas": {}})
    (out / "chunks").mkdir(exist_ok=True)
    return out


def _set_name(path: Path) -> str:
    return path.name.rsplit("-", 1)[0]


def _schema_list(schema: pa.Schema) -> list[list[str]]:
    return [[f.name, str(f.type)] for f in schema]


def _recorded_schema(path: Path) -> list | None:
    """The schema the run's manifest records for this chunk's set (None: none yet, or no manifest)."""
    path = run_path(path)
    m = path.parent.parent / MANIFEST
    if not m.exists():
        return None
    return json.loads(m.read_text()).get("schemas", {}).get(_set_name(path))


def _record_schema(path: Path, schema: pa.Schema) -> None:
    """Record a chunk set's schema in the manifest (first chunk), or raise if it differs from the recorded one."""
    path = run_path(path)
    m = path.parent.parent / MANIFEST
    if not m.exists():
        return
    manifest = json.loads(m.read_text())
    name, got = _set_name(path), _schema_list(schema)
    want = manifest.setdefault("schemas", {}).get(name)
    if want is None:
        manifest["schemas"][name] = got
        _write_json(m, manifest)
    elif want != got:
        raise ValueError(f"{path}: the code writes another schema than the run's earlier chunks "
                         f"({_schema_diff(want, got)}): their rows cannot be mixed; use a fresh --out")


def _schema_diff(want: list, got: list) -> str:
    a, b = {n: t for n, t in want}, {n: t for n, t in got}
    parts = [f"missing {sorted(set(a) - set(b))}"] if set(a) - set(b) else []
    parts += [f"extra {sorted(set(b) - set(a))}"] if set(b) - set(a) else []
    parts += [f"{n}: {a[n]} -> {b[n]}" for n in a if n in b and a[n] != b[n]]
    return "; ".join(parts) or "column order"


def chunk_file(out: Path, name: str, index: int) -> Path:
    """Path of chunk ``index`` of the chunk set ``name`` (``[A-Za-z0-9_-]`` only)."""
    return run_path(out) / "chunks" / f"{check_name(name)}-{index:05d}.parquet"


def check_chunk(path: Path, rows: int | None = None) -> str | None:
    """Why a chunk file cannot be kept (unreadable, a page checksum, another schema than the run's,
    not ``rows`` rows), or None when it passes."""
    try:
        where, kw = _pa_args(path)
        table = pq.read_table(where, page_checksum_verification=True, **kw)
    except Exception as e:  # noqa: BLE001 - any reader failure means the file is not usable
        return f"unreadable ({type(e).__name__}: {e})"
    want = _recorded_schema(path)
    if want is not None and want != _schema_list(table.schema):
        return f"another schema than the run's ({_schema_diff(want, _schema_list(table.schema))})"
    if rows is not None and table.num_rows != rows:
        return f"{table.num_rows} rows, expected {rows}"
    return None


def chunk_done(path: Path, rows: int | None = None, log: Callable[[str], None] = print) -> bool:
    """True if the chunk file exists and passes :func:`check_chunk`; a failing file is moved aside to
    ``<name>.bad`` (logged) so that it is redone."""
    if not path.exists():
        return False
    problem = check_chunk(path, rows)
    if problem is None:
        return True
    bad = path.with_name(path.name + ".bad")
    _move(path, bad)
    log(f"{path}: {problem}; moved to {bad.name}, redoing it")
    return False


def to_table(columns: Mapping[str, Any]) -> pa.Table:
    """Columns of equal length (NumPy arrays, lists, scalars broadcast) to a pyarrow Table."""
    n = max((len(v) for v in columns.values() if np.ndim(v) > 0), default=1)
    arrays = {}
    for k, v in columns.items():
        a = np.asarray(v)
        if a.ndim == 0:
            a = np.full(n, a.item())
        if a.ndim > 1:
            arrays[k] = pa.array(list(a.reshape(a.shape[0], -1)))
        else:
            arrays[k] = pa.array(a)
    return pa.table(arrays)


def write_chunk(path: Path, columns: Mapping[str, Any]) -> None:
    """Write a chunk atomically (page checksums, fsync before the rename); its schema must be the run's."""
    path = run_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = to_table(columns)
    _record_schema(path, table.schema)
    write_atomic(path, lambda tmp: pq.write_table(table, _pa_args(tmp)[0], write_page_checksum=True,
                                                  **_pa_args(tmp)[1]))


def gather(paths: list[Path], dest: Path) -> pa.Table:
    """Concatenate chunk files in the given order into ``dest``; return the table."""
    tables = [pq.read_table(_pa_args(p)[0], page_checksum_verification=True, **_pa_args(p)[1]) for p in paths]
    for p, t in zip(paths[1:], tables[1:]):
        if t.schema != tables[0].schema:
            raise ValueError(f"{p}: another schema than {paths[0]} "
                             f"({_schema_diff(_schema_list(tables[0].schema), _schema_list(t.schema))})")
    table = pa.concat_tables(tables) if tables else pa.table({})
    write_atomic(dest, lambda tmp: pq.write_table(table, _pa_args(tmp)[0], write_page_checksum=True,
                                                  **_pa_args(tmp)[1]))
    return table
