"""Content-addressed artifact store on zarr.

An artifact lives at ``<root>/<stage>/<key>/`` and is a zarr group whose arrays
carry dimension names (``xarray.open_zarr`` opens it). It is written whole into
``<root>/<stage>/.tmp-<key>-<host>-<pid>-<n>/``; the group attribute ``complete``
is written last and the directory is then renamed into place, so a reader never
sees a partial artifact: a directory at the final path is complete by
construction, and the attribute is checked as a second guard.

Just before the rename the writer records ``manifest.json``: every file of the
artifact with its size and BLAKE3 digest. :meth:`ArtifactStore.open` checks the sizes
each time and the checksums the first time a process opens an artifact, so a
chunk that was removed, truncated or altered on disk ends the job with a
:class:`DamagedArtifactError` naming the artifact instead of feeding zarr's fill
value or a corrupt chunk to the next stage. ``EELROM_VERIFY=sizes`` skips the
checksums (the sizes are always checked).

A root that is a URL (``s3://bucket/prefix``) gives the same store on object storage
(:mod:`eelrom.store.objects`), where a pointer object publishes an artifact instead of a rename.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import socket
import sys
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import blake3
import numpy as np
import zarr

from .. import __version__
from ..errors import DamagedArtifactError, MissingArtifactError, StoreIOError, describe_os_error

_counter = 0

#: the file in a temporary artifact in which a running job records how far it is (removed on completion)
PROGRESS_FILE = "progress.json"
#: the file of a complete artifact that lists its other files with their sizes and BLAKE3 digests
MANIFEST_FILE = "manifest.json"
#: artifacts (paths) whose checksums this process has verified
_verified: set[str] = set()
# zarr lists every file of a group as a possible member and warns about the manifest, which is none
warnings.filterwarnings("ignore", message=f"Object at {MANIFEST_FILE} is not recognized", module="zarr")


#: checksum algorithms a manifest may name; new manifests use BLAKE3 (about 15x SHA-256's speed on a
#: core without SHA instructions: benchmarks/bench_verify.py)
HASHES = {"blake3": blake3.blake3, "sha256": hashlib.sha256}


def file_digest(path: Path, algorithm: str = "blake3") -> str:
    """The hex digest of a file's bytes."""
    h = HASHES[algorithm]()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def _artifact_files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file() and p.name != MANIFEST_FILE)


def write_manifest(root: Path) -> dict[str, list]:
    """Record every file below ``root`` as ``{relative path: [size, BLAKE3 hex digest]}`` in its manifest.

    Returns
    -------
    the manifest's ``files`` mapping
    """
    files = {p.relative_to(root).as_posix(): [p.stat().st_size, file_digest(p)] for p in _artifact_files(root)}
    (root / MANIFEST_FILE).write_text(json.dumps({"algorithm": "blake3", "files": files}, sort_keys=True))
    return files


def manifest_problems(root: Path, checksums: bool = True) -> list[str]:
    """What is wrong with the files of the artifact at ``root`` against its manifest (empty: none).

    Returns
    -------
    one short phrase per problem, e.g. ``"states/c/0/1 is missing"``
    """
    return compare_to_manifest(
        lambda: (root / MANIFEST_FILE).read_text(),
        lambda: {p.relative_to(root).as_posix(): p.stat().st_size for p in _artifact_files(root)},
        lambda names, algorithm: {rel: file_digest(root / rel, algorithm) for rel in names} if checksums else None)


def compare_to_manifest(read_manifest, present, digests) -> list[str]:
    """The problems of an artifact against its manifest, wherever it is stored: ``read_manifest()``
    gives the manifest's text, ``present()`` {relative name: size} of what is there, and
    ``digests(names, algorithm)`` {name: hex digest} of those names, or None to check sizes only.

    Returns
    -------
    list of str
        One short phrase per problem (empty: none).
    """
    try:
        manifest = json.loads(read_manifest())
        files, algorithm = manifest["files"], manifest["algorithm"]
        HASHES[algorithm]
    except FileNotFoundError:
        return [f"{MANIFEST_FILE} is missing"]
    except (OSError, ValueError, KeyError, TypeError):
        return [f"{MANIFEST_FILE} is unreadable"]
    sizes = present()
    whole = [rel for rel, (size, _) in files.items() if sizes.get(rel) == size]
    actual = digests(whole, algorithm) or {}
    problems = []
    for rel, (size, digest) in files.items():
        if rel not in sizes:
            problems.append(f"{rel} is missing")
        elif sizes[rel] != size:
            problems.append(f"{rel} has {sizes[rel]} bytes instead of {size}")
        elif rel in actual and actual[rel] != digest:
            problems.append(f"{rel} does not match its checksum")
    return problems + [f"{rel} is not in the manifest" for rel in sorted(set(sizes) - set(files))]


def machine_info() -> dict[str, Any]:
    return {
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
    }


@dataclass(frozen=True)
class ArtifactRef:
    """Where an artifact is: stage name and key (and the command that makes it)."""

    stage: str
    key: str
    command: str = ""

    def __str__(self) -> str:
        return f"{self.stage}/{self.key}"


class Artifact:
    """A complete artifact opened for reading; arrays are read lazily. ``path``: its directory, or the
    URL of its zarr group on object storage."""

    def __init__(self, path: Path | str, ref: ArtifactRef):
        self.path = path
        self.ref = ref
        self.group = zarr.open_group(str(path), mode="r", zarr_format=3, use_consolidated=False)
        self.attrs: dict[str, Any] = dict(self.group.attrs)

    @property
    def config(self) -> dict:
        return self.attrs.get("config", {})

    @property
    def meta(self) -> dict:
        return self.attrs.get("meta", {})

    def upstream_key(self, name: str) -> str | None:
        return self.attrs.get("upstream", {}).get(name)

    def __contains__(self, name: str) -> bool:
        return name in self.group

    def array(self, name: str) -> zarr.Array:
        return self.group[name]

    def load(self, name: str) -> np.ndarray:
        return self.group[name][...]

    def dask(self, name: str):
        import dask.array as da

        return da.from_zarr(self.group[name])


class ArtifactWriter:
    """Collects arrays and attributes of one artifact in its temporary location: a directory, or a URL
    with ``put(relative name, bytes)`` writing one object below it."""

    def __init__(self, path: Path | str, put=None):
        self.path, self._put = path, put
        self.group = zarr.open_group(str(path), mode="w", zarr_format=3)
        self.attrs: dict[str, Any] = {}

    def write(self, name: str, data: np.ndarray, dims: Sequence[str], chunks: Sequence[int] | None = None) -> None:
        data = np.asarray(data)
        if data.ndim != len(dims):
            raise ValueError(f"array {name} has {data.ndim} dims but {len(dims)} names")
        with warnings.catch_warnings():  # fixed-width strings are "unstable" in the zarr v3 spec, fine for us
            warnings.simplefilter("ignore")
            self.group.create_array(name, data=data, chunks=tuple(chunks) if chunks else "auto",
                                    dimension_names=list(dims), overwrite=True)

    def progress(self, done: int, total: int) -> None:
        """Record that ``done`` of ``total`` units (e.g. time steps) are done; ``eelrom status`` shows it."""
        record = json.dumps({"done": int(done), "total": int(total), "time": time.time()})
        if self._put is not None:
            self._put(PROGRESS_FILE, record.encode())
            return
        tmp = self.path / f".{PROGRESS_FILE}"
        tmp.write_text(record)
        os.replace(tmp, self.path / PROGRESS_FILE)

    def create(self, name: str, shape: Sequence[int], dtype: Any, dims: Sequence[str],
               chunks: Sequence[int] | None = None) -> zarr.Array:
        """An empty array to fill piecewise (e.g. states by time chunks)."""
        return self.group.create_array(name, shape=tuple(shape), dtype=dtype,
                                       chunks=tuple(chunks) if chunks else "auto",
                                       dimension_names=list(dims), fill_value=np.nan, overwrite=True)


def writer_metadata(w: "ArtifactWriter", ref: ArtifactRef, config: Any, upstream: dict[str, str] | None,
                    started: float) -> dict:
    """The attributes a finished writer ``w`` gives its artifact: its own, the config, the upstream keys
    and ``meta`` (version, stage, key, when it started, its seconds, the machine, the process's peak memory).

    Returns
    -------
    dict
    """
    return _jsonable({**w.attrs, "config": config, "upstream": upstream or {},
                      "meta": {"eelrom_version": __version__, "stage": ref.stage, "key": ref.key,
                               "started": started, "seconds": time.time() - started, "machine": machine_info(),
                               "peak_rss_mb": peak_rss_mb(), **w.attrs.get("meta", {})}})


def peak_rss_mb() -> float | None:
    """The largest resident memory this process has held so far (MB), None where the OS does not say.

    Returns
    -------
    float or None
    """
    try:
        import resource
    except ImportError:
        return None
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return kb / (1 << 20) if sys.platform == "darwin" else kb / 1024


class ArtifactStore:
    """The artifact store rooted at a directory every worker can reach (a URL: on object storage)."""

    def __new__(cls, root: str | Path):
        if cls is ArtifactStore:
            from .objects import ObjectStore, is_url

            if is_url(root):
                return super().__new__(ObjectStore)
        return super().__new__(cls)

    def __init__(self, root: str | Path):
        self.root = Path(root).resolve()
        #: when the job writing through this store began (``time.time()``); the runner of a job sets it
        #: so that an artifact's ``meta.seconds`` is the whole job's wall time, not only its writing
        self.job_started: float | None = None

    def create(self) -> None:
        """Make the store's directory (and its parents) if it does not exist.

        Raises
        ------
        StoreIOError
            If the path is a file or cannot be created.
        """
        if self.root.exists() and not self.root.is_dir():
            raise StoreIOError(f"the store {self.root} is a file, not a directory; name a directory with --store")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreIOError(f"cannot create the store {self.root}: {describe_os_error(exc)}") from None

    def path(self, ref: ArtifactRef) -> Path:
        return self.root / ref.stage / ref.key

    def exists(self, ref: ArtifactRef) -> bool:
        """True when a complete artifact is at ``ref``."""
        p = self.path(ref)
        if not (p / "zarr.json").is_file():
            return False
        try:
            meta = json.loads((p / "zarr.json").read_text())
        except (OSError, json.JSONDecodeError):
            return False
        return bool(meta.get("attributes", {}).get("complete"))

    def partial(self, ref: ArtifactRef) -> list[Path]:
        d = self.root / ref.stage
        return sorted(d.glob(f".tmp-{ref.key}-*")) if d.is_dir() else []

    def progress(self, ref: ArtifactRef) -> float | None:
        """The fraction done of the furthest running job writing ``ref`` (from its
        :meth:`ArtifactWriter.progress`), or None if no live writer's temporary records one."""
        return progress_of(p / PROGRESS_FILE for p in self.partial(ref) if not _dead_writer(p))

    def open(self, ref: ArtifactRef, verify: bool = True) -> Artifact:
        """The complete artifact at ``ref``, its files checked against its manifest (see the module doc).

        Raises
        ------
        MissingArtifactError
            If it does not exist or is incomplete.
        DamagedArtifactError
            If a file is missing, has the wrong size or (first open in this process) the wrong checksum.
        """
        if not self.exists(ref):
            raise self._missing(ref)
        path = self.path(ref)
        if verify:
            self.verify(ref)
        return Artifact(path, ref)

    def verify(self, ref: ArtifactRef, checksums: bool | None = None) -> None:
        """Check the complete artifact at ``ref`` against its manifest; raises DamagedArtifactError.

        ``checksums`` None: the first time this process checks ``ref`` unless ``EELROM_VERIFY=sizes``.
        """
        path = self.path(ref)
        if checksums is None:
            checksums = str(path) not in _verified and os.environ.get("EELROM_VERIFY", "all") != "sizes"
        problems = manifest_problems(path, checksums)
        if problems:
            raise self._damaged(ref, problems)
        if checksums:
            _verified.add(str(path))

    def _missing(self, ref: ArtifactRef) -> MissingArtifactError:
        """The error for ``ref`` not being complete: incomplete or absent, and the command that makes it."""
        how = f"; make it with `{ref.command}`" if ref.command else ""
        state = "is incomplete" if self.partial(ref) else "does not exist"
        return MissingArtifactError(f"{ref.stage} artifact {ref.key} {state} in {self.root}{how}")

    def _damaged(self, ref: ArtifactRef, problems: list[str]) -> DamagedArtifactError:
        """The error for ``ref`` failing its manifest: the first problem, and how to remake it."""
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        return DamagedArtifactError(
            f"{ref.stage} artifact {ref.key} in {self.root} is damaged: {problems[0]}{more}; remove it with "
            f"`eelrom verify --remove` and rerun to remake it" + (f" (`{ref.command}`)" if ref.command else ""))

    @contextmanager
    def writer(self, ref: ArtifactRef, *, config: Any, upstream: dict[str, str] | None = None,
               force: bool = False) -> Iterator[ArtifactWriter]:
        """Write an artifact atomically; on any exception nothing complete is left behind."""
        global _counter
        _counter += 1
        final = self.path(ref)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.parent / f".tmp-{ref.key}-{socket.gethostname()}-{os.getpid()}-{_counter}"
        if tmp.exists():
            shutil.rmtree(tmp)
        w = ArtifactWriter(tmp)
        t0 = time.time() if self.job_started is None else self.job_started
        try:
            yield w
            w.group.attrs.update(writer_metadata(w, ref, config, upstream, t0))
            (tmp / PROGRESS_FILE).unlink(missing_ok=True)
            w.group.attrs["complete"] = True
            write_manifest(tmp)  # last: it covers the attributes too
            if final.exists():
                if not force and self.exists(ref):
                    shutil.rmtree(tmp)  # someone else completed it first: identical content
                    return
                trash = final.parent / f".trash-{ref.key}-{os.getpid()}-{_counter}"
                final.rename(trash)
                shutil.rmtree(trash, ignore_errors=True)
            tmp.rename(final)
            self._clean_stale(ref)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise

    def _clean_stale(self, ref: ArtifactRef) -> None:
        """Remove temporaries of ``ref`` left by dead processes on this host."""
        for p in self.partial(ref):
            if _dead_writer(p):
                shutil.rmtree(p, ignore_errors=True)

    def complete_refs(self) -> list[ArtifactRef]:
        """Every complete artifact in the store, by stage and key."""
        if not self.root.is_dir():
            return []
        refs = [ArtifactRef(d.name, k) for d in sorted(self.root.iterdir()) if d.is_dir() and not d.name.startswith(".")
                for k in self.list(d.name)]
        return [r for r in refs if self.exists(r)]

    def damaged(self, refs: Sequence[ArtifactRef] | None = None) -> list[tuple[ArtifactRef, list[str]]]:
        """(ref, problems) of each complete artifact (of ``refs``, default all) whose files fail their
        manifest, sizes and checksums."""
        out = []
        for ref in self.complete_refs() if refs is None else [r for r in refs if self.exists(r)]:
            problems = manifest_problems(self.path(ref), checksums=True)
            if problems:
                out.append((ref, problems))
            else:
                _verified.add(str(self.path(ref)))
        return out

    def remove(self, ref: ArtifactRef) -> None:
        """Delete an artifact (first renamed out of place, so no reader sees it half removed)."""
        final = self.path(ref)
        trash = final.parent / f".trash-{ref.key}-{os.getpid()}"
        final.rename(trash)
        shutil.rmtree(trash, ignore_errors=True)

    def list(self, stage: str) -> list[str]:
        d = self.root / stage
        if not d.is_dir():
            return []
        return sorted(p.name for p in d.iterdir() if not p.name.startswith("."))


def progress_of(records) -> float | None:
    """The largest fraction done among progress records, each a path whose ``read_text`` gives
    ``{"done": .., "total": ..}``; unreadable ones are skipped.

    Returns
    -------
    float or None
        None when no record is readable.
    """
    best = None
    for record in records:
        try:
            rec = json.loads(record.read_text())
            frac = min(max(rec["done"] / rec["total"], 0.0), 1.0)
        except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
            continue
        best = frac if best is None else max(best, frac)
    return best


def _dead_writer(tmp: Path) -> bool:
    """True if the temporary artifact ``tmp`` (``.tmp-<key>-<host>-<pid>-<n>``) was left by a process
    of this host that no longer runs (a writer on another host is never judged dead)."""
    parts = tmp.name.split("-")
    try:
        pid = int(parts[-2])
    except (ValueError, IndexError):
        return False
    return "-".join(parts[2:-2]) == socket.gethostname() and not _pid_alive(pid)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _jsonable(obj: Any) -> Any:
    """Attributes must be JSON: convert numpy scalars/arrays and tuples."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if hasattr(obj, "model_dump"):
        return obj.model_dump(mode="json")
    return obj
