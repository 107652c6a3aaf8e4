"""Episode tables on disk: atomic Parquet chunks, resumable chunk sets, and their manifest.

A sweep (or a parameter search) writes one Parquet file per chunk of episodes. A chunk file appears
atomically (written to a temporary name, then renamed), so a run killed mid-chunk leaves no partial
file and loses at most the chunk in flight; rerunning the same command skips every chunk on disk.
The manifest pins the run's configuration: resuming into a directory made by another configuration is
an error, never a silent mix.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

MANIFEST = "manifest.json"


def config_digest(config: Mapping[str, Any]) -> str:
    """Stable short hash of a JSON-serialisable configuration."""
    blob = json.dumps(config, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def read_manifest(out: str | Path) -> dict | None:
    """The manifest of a run directory, or None when there is none yet."""
    path = Path(out) / MANIFEST
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: unreadable manifest ({e}); remove the directory or pick another --out") from None


def open_run_dir(out: str | Path, config: Mapping[str, Any]) -> Path:
    """Create ``out`` (or reopen it for resuming); raise if it holds another configuration's run."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / MANIFEST
    digest = config_digest(config)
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
    else:
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"digest": digest, "config": config}, indent=2, sort_keys=True, default=str))
        os.replace(tmp, path)
    (out / "chunks").mkdir(exist_ok=True)
    return out


def chunk_file(out: Path, name: str, index: int) -> Path:
    """Path of chunk ``index`` of the chunk set ``name``."""
    return Path(out) / "chunks" / f"{name}-{index:05d}.parquet"


def chunk_done(path: Path) -> bool:
    """True if the chunk file exists and reads back as Parquet."""
    if not path.exists():
        return False
    try:
        pq.read_metadata(path)
        return True
    except Exception:  # a corrupt file is redone  # noqa: BLE001
        path.unlink(missing_ok=True)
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
    """Write a chunk atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(to_table(columns), tmp)
    os.replace(tmp, path)


def gather(paths: list[Path], dest: Path) -> pa.Table:
    """Concatenate chunk files in the given order into ``dest``; return the table."""
    table = pa.concat_tables([pq.read_table(p) for p in paths]) if paths else pa.table({})
    tmp = dest.with_name(dest.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, dest)
    return table
