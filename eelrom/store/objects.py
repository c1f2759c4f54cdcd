"""The artifact store on object storage: ``--store s3://bucket/prefix`` (any fsspec URL with a scheme).

Object storage has no rename, so an artifact is published by a pointer instead. A writer puts the
zarr group under ``<stage>/<key>/.tmp-<key>-<host>-<pid>-<n>/`` (its own prefix), records its
manifest there last, and then writes one small object, ``<stage>/<key>/COMPLETE``, naming that
prefix. A single PUT is atomic on S3 (a reader sees the whole object or none), so an artifact
exists exactly when its COMPLETE object does, and a reader only ever opens the prefix it names. A
writer killed before that PUT leaves a prefix no stage reads; the next writer of the key (on the
same host, once that process is gone) or ``eelrom verify --remove`` deletes it. Two workers that
race on one key both publish whole, identical artifacts; the last pointer wins and the other
prefix is removed.

The manifest, sizes and checksums, is the local store's (:mod:`eelrom.store`): ``open`` checks the
sizes (one listing) and, the first time a process opens the artifact, the checksums (every object
read once), and ``eelrom verify`` checks both.

Credentials and the endpoint come from the environment as for any fsspec filesystem, e.g.
``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY`` and ``FSSPEC_S3_ENDPOINT_URL`` (an S3 server that
is not AWS's).
"""

from __future__ import annotations

import json
import os
import socket
import time
from contextlib import contextmanager
from typing import Any, Iterator, Sequence

from ..errors import StoreIOError, describe_os_error
from . import (HASHES, MANIFEST_FILE, PROGRESS_FILE, Artifact, ArtifactRef, ArtifactStore, ArtifactWriter,
               _dead_writer, _verified, compare_to_manifest, progress_of, writer_metadata)

#: the object whose presence makes an artifact complete; it names the prefix that holds the artifact
COMPLETE_FILE = "COMPLETE"
_counter = 0


def is_url(root: Any) -> bool:
    """True when ``root`` names object storage (``scheme://...``) rather than a directory.

    Returns
    -------
    bool

    Examples
    --------
    >>> is_url("s3://bucket/prefix"), is_url("eelrom-store"), is_url("file:///tmp/store")
    (True, False, False)
    """
    text = str(root)
    return "://" in text and not text.startswith("file://")


class ObjectStore(ArtifactStore):
    """The artifact store at the fsspec URL ``root`` (see the module docstring)."""

    def __init__(self, root: str):
        import fsspec
        import fsspec.config

        fsspec.config.set_conf_env(fsspec.config.conf)  # FSSPEC_S3_* set after fsspec was imported count too
        self.root = str(root).rstrip("/")
        self.protocol = self.root.split("://", 1)[0]
        try:
            # no listings cache: other processes publish, and s3fs answers a read from a cached listing
            fs, self._base = fsspec.core.url_to_fs(self.root, use_listings_cache=False)
        except (ImportError, ValueError) as exc:
            raise StoreIOError(f"the store {self.root} cannot be opened: {exc}") from None
        self.fs = _Guarded(fs, self.root)
        self.job_started: float | None = None

    # ---------------------------------------------------------------- where things are

    def _key_dir(self, ref: ArtifactRef) -> str:
        return f"{self._base}/{ref.stage}/{ref.key}"

    def _url(self, path: str) -> str:
        return f"{self.protocol}://{path}"

    def _published(self, ref: ArtifactRef) -> str | None:
        """The prefix (fs path) COMPLETE names, or None."""
        try:
            name = json.loads(self.fs.cat_file(f"{self._key_dir(ref)}/{COMPLETE_FILE}"))["prefix"]
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, TypeError):
            return None
        return f"{self._key_dir(ref)}/{name}"

    def path(self, ref: ArtifactRef) -> str:
        """The URL of the complete artifact's zarr group (of the key when it has none)."""
        published = self._published(ref)
        return self._url(published or self._key_dir(ref))

    # ---------------------------------------------------------------- state

    def create(self) -> None:
        """Make the store's prefix (and on S3 its bucket) if it does not exist.

        Raises
        ------
        StoreIOError
            If the storage cannot be reached or refuses.
        """
        self.fs.makedirs(self._base, exist_ok=True)

    def exists(self, ref: ArtifactRef) -> bool:
        """True when the artifact's COMPLETE object names a prefix."""
        return self._published(ref) is not None

    def partial(self, ref: ArtifactRef) -> list[str]:
        """The writer prefixes of ``ref`` that COMPLETE does not name (running or left by a dead writer)."""
        try:
            entries = self.fs.ls(self._key_dir(ref), detail=False)
        except FileNotFoundError:
            return []
        published = self._published(ref)
        return sorted(e for e in entries if e.rsplit("/", 1)[-1].startswith(".tmp-") and e != published)

    def progress(self, ref: ArtifactRef) -> float | None:
        """The fraction done of the furthest live writer of ``ref`` that records one."""
        return progress_of(_Record(self.fs, f"{p}/{PROGRESS_FILE}") for p in self.partial(ref)
                           if not _dead_writer(_Name(p)))

    def open(self, ref: ArtifactRef, verify: bool = True) -> Artifact:
        """The complete artifact at ``ref``, checked against its manifest.

        Returns
        -------
        Artifact

        Raises
        ------
        MissingArtifactError
            If it does not exist or is incomplete.
        DamagedArtifactError
            If an object is missing, has the wrong size or (first open here) the wrong checksum.
        """
        published = self._published(ref)
        if published is None:
            raise self._missing(ref)
        if verify:
            self._check(ref, published, None)
        return Artifact(self._url(published), ref)

    def verify(self, ref: ArtifactRef, checksums: bool | None = None) -> None:
        """Check the complete artifact at ``ref`` against its manifest; raises DamagedArtifactError."""
        published = self._published(ref)
        if published is None:
            raise self._missing(ref)
        self._check(ref, published, checksums)

    def _check(self, ref: ArtifactRef, prefix: str, checksums: bool | None) -> None:
        if checksums is None:
            checksums = self._url(prefix) not in _verified and os.environ.get("EELROM_VERIFY", "all") != "sizes"
        problems = manifest_problems(self.fs, prefix, checksums)
        if problems:
            raise self._damaged(ref, problems)
        if checksums:
            _verified.add(self._url(prefix))

    # ---------------------------------------------------------------- writing

    @contextmanager
    def writer(self, ref: ArtifactRef, *, config: Any, upstream: dict[str, str] | None = None,
               force: bool = False) -> Iterator[ArtifactWriter]:
        """Write an artifact under a prefix of its own and publish it with one PUT of COMPLETE; on any
        exception the prefix is removed and nothing is published."""
        global _counter
        _counter += 1
        name = f".tmp-{ref.key}-{socket.gethostname()}-{os.getpid()}-{_counter}"
        prefix = f"{self._key_dir(ref)}/{name}"
        t0 = time.time() if self.job_started is None else self.job_started
        try:
            w = ArtifactWriter(self._url(prefix), put=lambda rel, data: self.fs.pipe_file(f"{prefix}/{rel}", data))
            yield w
            w.group.attrs.update(writer_metadata(w, ref, config, upstream, t0))
            try:
                self.fs.rm_file(f"{prefix}/{PROGRESS_FILE}")
            except FileNotFoundError:
                pass
            w.group.attrs["complete"] = True
            write_manifest(self.fs, prefix)
            old = self._published(ref)
            if old is not None and not force:
                self.fs.rm(prefix, recursive=True)  # someone else completed it first: identical content
                return
            self.fs.pipe_file(f"{self._key_dir(ref)}/{COMPLETE_FILE}", json.dumps({"prefix": name}).encode())
            if old is not None:
                self.fs.rm(old, recursive=True)
            self._clean_stale(ref)
        except BaseException:
            try:
                self.fs.rm(prefix, recursive=True)
            except (OSError, FileNotFoundError):
                pass
            raise

    def _clean_stale(self, ref: ArtifactRef) -> None:
        for p in self.partial(ref):
            if _dead_writer(_Name(p)):
                self.fs.rm(p, recursive=True)

    def remove(self, ref: ArtifactRef) -> None:
        """Delete an artifact: its COMPLETE object first (no reader opens it after that), then its objects."""
        self.fs.rm_file(f"{self._key_dir(ref)}/{COMPLETE_FILE}")
        self.fs.rm(self._key_dir(ref), recursive=True)

    # ---------------------------------------------------------------- listing

    def complete_refs(self) -> list[ArtifactRef]:
        """Every complete artifact in the store, by stage and key."""
        try:
            markers = self.fs.glob(f"{self._base}/*/*/{COMPLETE_FILE}")
        except FileNotFoundError:
            return []
        return [ArtifactRef(*m.rsplit("/", 3)[1:3]) for m in sorted(markers)]

    def list(self, stage: str) -> list[str]:
        return sorted(r.key for r in self.complete_refs() if r.stage == stage)

    def damaged(self, refs: Sequence[ArtifactRef] | None = None) -> list[tuple[ArtifactRef, list[str]]]:
        """(ref, problems) of each complete artifact (of ``refs``, default all) whose objects fail their
        manifest, sizes and checksums."""
        out = []
        for ref in self.complete_refs() if refs is None else refs:
            published = self._published(ref)
            if published is None:
                continue
            problems = manifest_problems(self.fs, published, checksums=True)
            if problems:
                out.append((ref, problems))
            else:
                _verified.add(self._url(published))
        return out


class _Guarded:
    """The filesystem ``fs`` whose calls raise :class:`StoreIOError` (one sentence naming the store) for
    anything but a missing object: credentials, the endpoint, permissions, a full bucket."""

    def __init__(self, fs, root: str):
        self._fs, self._root = fs, root

    def __getattr__(self, name: str):
        attr = getattr(self._fs, name)
        if not callable(attr):
            return attr

        def call(*args, **kwargs):
            try:
                return attr(*args, **kwargs)
            except FileNotFoundError:
                raise
            except Exception as exc:  # botocore, aiohttp and s3fs raise their own types
                raise StoreIOError(f"the store {self._root} failed ({name}): {_phrase(exc)}") from None

        return call


class _Record:
    """An object read like a file: what :func:`eelrom.store.progress_of` reads."""

    def __init__(self, fs, path: str):
        self.fs, self.path = fs, path

    def read_text(self) -> str:
        return self.fs.cat_file(self.path).decode()


class _Name:
    """What :func:`eelrom.store._dead_writer` reads of a writer prefix: its last path component."""

    def __init__(self, path: str):
        self.name = path.rsplit("/", 1)[-1]


def _objects(fs, prefix: str) -> dict[str, int]:
    """{path relative to ``prefix``: size} of every object below it but the manifest."""
    found = fs.find(prefix, detail=True, withdirs=False)
    return {p[len(prefix) + 1:]: int(info["size"]) for p, info in found.items()
            if p[len(prefix) + 1:] not in (MANIFEST_FILE, "")}


def _read_all(fs, prefix: str, names: list[str]) -> dict[str, bytes]:
    """The bytes of the objects ``names`` below ``prefix``, fetched concurrently (one batch).

    Returns
    -------
    dict
        {name: bytes}
    """
    if not names:
        return {}
    got = fs.cat([f"{prefix}/{n}" for n in names], on_error="raise")
    return {n: got[f"{prefix}/{n}"] for n in names}


def write_manifest(fs, prefix: str) -> dict[str, list]:
    """Record every object below ``prefix`` with its size and BLAKE3 digest in its manifest.

    Returns
    -------
    dict
        The manifest's ``files`` mapping, ``{relative path: [size, hex digest]}``.
    """
    sizes = _objects(fs, prefix)
    data = _read_all(fs, prefix, sorted(sizes))
    files = {rel: [sizes[rel], HASHES["blake3"](data[rel]).hexdigest()] for rel in sorted(sizes)}
    fs.pipe_file(f"{prefix}/{MANIFEST_FILE}", json.dumps({"algorithm": "blake3", "files": files},
                                                         sort_keys=True).encode())
    return files


def manifest_problems(fs, prefix: str, checksums: bool = True) -> list[str]:
    """What is wrong with the objects below ``prefix`` against its manifest (empty: none).

    Returns
    -------
    list of str
        One short phrase per problem, as :func:`eelrom.store.manifest_problems` gives.
    """
    return compare_to_manifest(
        lambda: fs.cat_file(f"{prefix}/{MANIFEST_FILE}"), lambda: _objects(fs, prefix),
        lambda names, algorithm: {rel: HASHES[algorithm](data).hexdigest()
                                  for rel, data in _read_all(fs, prefix, names).items()} if checksums else None)


def _phrase(exc: BaseException) -> str:
    """An object-storage error as a short phrase."""
    if isinstance(exc, OSError) and exc.errno:
        return describe_os_error(exc)
    return (str(exc).splitlines() or [type(exc).__name__])[0] or type(exc).__name__
