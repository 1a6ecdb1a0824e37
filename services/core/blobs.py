"""The blob store: every big thing the service keeps, outside Redis.

Class maps (the bytes of :func:`saferoute.mapfile.to_bytes`), landmark tables, previews,
satellite mosaics, route documents and files, uploaded tracks and mission files, replay
frames. A blob is named by the sha256 of its bytes (content addressed), never changes
(immutable), and appears whole or not at all (written atomically); Redis records only name
blobs by digest, so Redis holds small records only.

Two backends behind one interface (:class:`BlobStore`):

- :class:`LocalBlobs`, a folder (``<root>/<aa>/<digest>``): the embedded default
  (``saferoute up``, tests). A blob is written to a temporary file in its folder, fsynced and
  renamed into place: a reader sees all of it or nothing.
- :class:`S3Blobs`, a bucket of an S3-compatible object store (SeaweedFS in compose): the
  production setting, shared by every host. A PUT is atomic by the protocol. Reads go through
  a local cache folder laid out like :class:`LocalBlobs` (downloaded, verified against the
  digest, renamed into place), so a worker memory-maps a landmark table instead of copying it.
  While the store is away, calls retry for ``blobs_retry_s``, then raise
  :class:`BlobStoreUnavailableError` (a job is retried; the API answers 503).

The service writes blobs with :func:`put` (marked *fresh* in Redis first) and deletes the ones
no record names any more with :mod:`services.core.blobgc` (the janitor, on an interval); how
much each tenant's records hold is accounted in :mod:`services.core.usage`.

Landmark tables are uncompressed ``.npz`` files (float32 distances do not compress), loaded
with ``allow_pickle=False`` so a blob can never carry code, and memory-mapped from the file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import logging
import os
import re
import struct
import tempfile
import time
import zipfile
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from datetime import datetime
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import urlsplit

import numpy as np
from redis import Redis

from saferoute.planner import LANDMARK_COUNT, Landmarks
from services.core import keys
from services.core.settings import Settings

log = logging.getLogger(__name__)

DIGEST = re.compile(r"[0-9a-f]{64}")
T = TypeVar("T")


class BlobMissingError(LookupError):
    """No blob of that digest is stored."""


class BlobStoreUnavailableError(RuntimeError):
    """The object store did not answer within ``blobs_retry_s``: retry later."""


def digest_of(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _checked(digest: str) -> str:
    if not DIGEST.fullmatch(digest):
        raise ValueError(f"{digest!r} is not a sha256 hex digest")
    return digest


class BlobStore(ABC):
    """Content-addressed, immutable blobs."""

    @abstractmethod
    def put(self, data: bytes) -> str:
        """Store ``data`` (a no-op when it is stored already); its digest."""

    @abstractmethod
    def path(self, digest: str) -> Path:
        """A local file holding the blob's bytes (to memory-map; never write to it).

        Raises :class:`BlobMissingError` when no such blob is stored."""

    def get(self, digest: str) -> bytes:
        return self.path(digest).read_bytes()

    @abstractmethod
    def exists(self, digest: str) -> bool: ...

    @abstractmethod
    def listing(self) -> Iterator[tuple[str, float, int]]:
        """Every stored blob: ``(digest, when it was stored [epoch s], size [bytes])``."""

    @abstractmethod
    def delete(self, digest: str) -> None:
        """Remove the blob (no error when it is not stored). Only :mod:`services.core.blobgc`
        deletes, under its protocol with :func:`put`."""


def _write_atomic(target: Path, data: bytes) -> None:
    """``data`` at ``target``, whole or not at all (temp file, fsync, rename)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".tmp-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o444)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class LocalBlobs(BlobStore):
    """Blobs in a folder: ``<root>/<first 2 hex>/<digest>``."""

    def __init__(self, root: Path) -> None:
        self.root = root
        root.mkdir(parents=True, exist_ok=True)

    def file(self, digest: str) -> Path:
        d = _checked(digest)
        return self.root / d[:2] / d

    def put(self, data: bytes) -> str:
        digest = digest_of(data)
        target = self.file(digest)
        if not target.exists():
            _write_atomic(target, data)
        return digest

    def path(self, digest: str) -> Path:
        target = self.file(digest)
        if not target.is_file():
            raise BlobMissingError(f"blob {digest} is not stored")
        return target

    def exists(self, digest: str) -> bool:
        return self.file(digest).is_file()

    def listing(self) -> Iterator[tuple[str, float, int]]:
        for path in self.root.glob("??/*"):
            name = path.name
            try:
                st = path.stat()
            except FileNotFoundError:
                continue
            if DIGEST.fullmatch(name):
                yield name, st.st_mtime, st.st_size
            elif name.startswith(".tmp-") and time.time() - st.st_mtime > 24 * 3600:
                path.unlink(missing_ok=True)  # left by a writer killed mid-write

    def delete(self, digest: str) -> None:
        self.file(digest).unlink(missing_ok=True)


class S3Blobs(BlobStore):
    """Blobs in an S3 bucket (key ``sha256/<digest>``), read through a local cache folder."""

    def __init__(
        self,
        url: str,
        cache: Path,
        access_key: str | None = None,
        secret_key: str | None = None,
        retry_s: float = 30.0,
    ) -> None:
        from minio import Minio

        parts = urlsplit(url)
        self.bucket = parts.path.strip("/")
        if parts.scheme not in ("http", "https") or not parts.netloc or not self.bucket:
            raise ValueError(
                f"blobs_s3_url must be http(s)://HOST:PORT/BUCKET, got scheme {parts.scheme!r}"
            )
        self.client = Minio(
            parts.netloc,
            access_key=access_key,
            secret_key=secret_key,
            secure=parts.scheme == "https",
        )
        self.cache = LocalBlobs(cache)
        self.retry_s = retry_s
        self._bucket_ready = False

    @staticmethod
    def key(digest: str) -> str:
        return f"sha256/{_checked(digest)}"

    def _call(self, what: str, fn: Callable[[], T]) -> T:
        """``fn()``, retried while the store does not answer (connection errors, 5xx)."""
        from minio.error import S3Error, ServerError
        from urllib3.exceptions import HTTPError

        deadline = time.monotonic() + self.retry_s
        delay = 0.2
        while True:
            try:
                if not self._bucket_ready:
                    if not self.client.bucket_exists(self.bucket):
                        try:
                            self.client.make_bucket(self.bucket)
                        except S3Error as exc:
                            if exc.code not in ("BucketAlreadyOwnedByYou", "BucketAlreadyExists"):
                                raise
                    self._bucket_ready = True
                return fn()
            except (HTTPError, ServerError, OSError) as exc:
                if time.monotonic() + delay > deadline:
                    raise BlobStoreUnavailableError(
                        f"the object store did not answer ({what}) within {self.retry_s:.0f} s"
                    ) from exc
                log.warning("object store: %s failed (%s); retrying", what, type(exc).__name__)
                time.sleep(delay)
                delay = min(delay * 2, 2.0)

    def _stat(self, digest: str) -> bool:
        from minio.error import S3Error

        try:
            self.client.stat_object(self.bucket, self.key(digest))
        except S3Error as exc:
            if exc.code in ("NoSuchKey", "NoSuchObject", "ResourceNotFound"):
                return False
            raise
        return True

    def exists(self, digest: str) -> bool:
        if self.cache.exists(digest):
            return True
        return self._call("stat", lambda: self._stat(digest))

    def listing(self) -> Iterator[tuple[str, float, int]]:
        def page() -> list[tuple[str, float, int]]:
            found = []
            for obj in self.client.list_objects(self.bucket, prefix="sha256/", recursive=True):
                name = (obj.object_name or "").removeprefix("sha256/")
                modified = obj.last_modified
                if DIGEST.fullmatch(name) and isinstance(modified, datetime):
                    found.append((name, modified.timestamp(), int(obj.size or 0)))
            return found

        yield from self._call("list", page)

    def delete(self, digest: str) -> None:
        self._call("delete", lambda: self.client.remove_object(self.bucket, self.key(digest)))
        self.cache.delete(digest)

    def put(self, data: bytes) -> str:
        digest = digest_of(data)

        def upload() -> None:
            if not self._stat(digest):
                self.client.put_object(self.bucket, self.key(digest), io.BytesIO(data), len(data))

        self._call("put", upload)
        if not self.cache.exists(digest):
            _write_atomic(self.cache.file(digest), data)
        return digest

    def path(self, digest: str) -> Path:
        if self.cache.exists(digest):
            return self.cache.file(digest)
        from minio.error import S3Error

        def download() -> bytes | None:
            try:
                response = self.client.get_object(self.bucket, self.key(digest))
            except S3Error as exc:
                if exc.code in ("NoSuchKey", "NoSuchObject", "ResourceNotFound"):
                    return None
                raise
            try:
                return bytes(response.read())
            finally:
                response.close()
                response.release_conn()

        data = self._call("get", download)
        if data is None:
            raise BlobMissingError(f"blob {digest} is not stored")
        if digest_of(data) != digest:  # a corrupt object never enters the cache
            raise BlobStoreUnavailableError(f"blob {digest} came back with other bytes")
        _write_atomic(self.cache.file(digest), data)
        return self.cache.file(digest)


def default_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "saferoute" / "blobs"


_STORES: dict[tuple[str, str], BlobStore] = {}


def store(settings: Settings) -> BlobStore:
    """The process's blob store for ``settings`` (one client per process)."""
    folder = settings.blobs_dir or default_dir()
    url = settings.blobs_s3_url or ""
    cache_key = (str(folder), url)
    if cache_key not in _STORES:
        if url:
            ak, sk = settings.blobs_s3_access_key, settings.blobs_s3_secret_key
            _STORES[cache_key] = S3Blobs(
                url,
                folder,
                ak.get_secret_value() if ak else None,
                sk.get_secret_value() if sk else None,
                settings.blobs_retry_s,
            )
        else:
            _STORES[cache_key] = LocalBlobs(folder)
    return _STORES[cache_key]


# ---------------------------------------------------------------------------- writing

# KEYS: fresh, doomed. ARGV: now, how long a deletion may take [s], digests. Marks each digest
# fresh (written now); returns the digests a collection is deleting at this moment.
_MARK = """
local busy = {}
for i = 3, #ARGV do
  redis.call('ZADD', KEYS[1], ARGV[1], ARGV[i])
  local d = redis.call('ZSCORE', KEYS[2], ARGV[i])
  if d and tonumber(d) > tonumber(ARGV[1]) - tonumber(ARGV[2]) then busy[#busy + 1] = ARGV[i] end
end
return busy
"""


def deletion_bound_s(settings: Settings) -> float:
    """How long a collection's deletion of one blob may take (its retries while the object
    store is away included); a writer waits that long at most, and a mark of a deletion older
    than this is ignored (a collector that died mid-deletion)."""
    return 2 * settings.blobs_retry_s + 30


def put(conn: Redis, settings: Settings, data: dict[str, bytes]) -> dict[str, str]:
    """Store the blobs of a record about to be filed; ``name -> digest``. The one way the
    service writes blobs.

    Each digest is marked *fresh* in Redis before anything else, so a collection
    (:mod:`services.core.blobgc`) cannot delete it from then on. A blob stored already (a
    re-used blob, which no record may have named for a while) keeps its mark for
    ``blobs_gc_grace_s``, time to file its record; a new blob drops it once written: being
    younger than the grace period protects it as well (Redis keeps no mark per new blob). A
    blob a collection is deleting at this very moment is waited for, then written again.
    """
    named = {name: digest_of(b) for name, b in data.items()}
    mark = conn.register_script(_MARK)
    bound = deletion_bound_s(settings)
    args: list[str | float] = [time.time(), bound, *sorted(set(named.values()))]
    busy = {d.decode() for d in mark(keys=[keys.BLOBS_FRESH, keys.BLOBS_DOOMED], args=args)}
    deadline = time.monotonic() + bound
    while busy and time.monotonic() < deadline:
        time.sleep(0.05)
        busy = {d for d in busy if conn.zscore(keys.BLOBS_DOOMED, d) is not None}
    target = store(settings)
    new = []
    for b in data.values():
        digest = digest_of(b)
        if not target.exists(digest):
            new.append(digest)
        target.put(b)
    if new:
        conn.zrem(keys.BLOBS_FRESH, *new)
    return named


# ---------------------------------------------------------------------------- landmarks


def landmarks_to_bytes(lm: Landmarks) -> bytes:
    """Every field of the dataclass: arrays as they are, numbers and tuples as arrays, with a
    manifest naming which is which (so fields the library adds travel without code here)."""
    arrays: dict[str, Any] = {}
    kinds: dict[str, str] = {}
    for f in dataclasses.fields(lm):
        value = getattr(lm, f.name)
        if isinstance(value, np.ndarray):
            kinds[f.name] = "array"
        elif isinstance(value, tuple):
            kinds[f.name] = "tuple"
        elif isinstance(value, bool | int):
            kinds[f.name] = "int"
        elif isinstance(value, float):
            kinds[f.name] = "float"
        else:
            raise TypeError(f"Landmarks.{f.name} is a {type(value).__name__}; not storable")
        arrays[f.name] = np.asarray(value)
    arrays["__kinds__"] = np.frombuffer(json.dumps(kinds).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # stored, not deflated: each member can be memory-mapped
    return buf.getvalue()


def _mapped(path: Path, zf: zipfile.ZipFile, member: str) -> np.ndarray[Any, Any]:
    """The ``.npy`` member of an uncompressed zip, memory-mapped read-only (zero copies)."""
    info = zf.getinfo(member)
    if info.compress_type != zipfile.ZIP_STORED:
        return np.asarray(np.load(io.BytesIO(zf.read(member)), allow_pickle=False))
    with path.open("rb") as f:
        f.seek(info.header_offset)
        local = f.read(30)
        name_len, extra_len = struct.unpack("<HH", local[26:30])
        start = info.header_offset + 30 + name_len + extra_len
        f.seek(start)
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        if dtype.hasobject:
            raise ValueError(f"{member} holds Python objects")
        offset = f.tell()
    if not shape or int(np.prod(shape)) == 0:
        return np.zeros(shape, dtype=dtype)
    mapped: np.ndarray[Any, Any] = np.memmap(
        path, dtype=dtype, mode="r", offset=offset, shape=shape, order="F" if fortran else "C"
    )
    return mapped


def landmarks_from_file(path: Path) -> Landmarks | None:
    """The landmarks of a blob file, arrays memory-mapped; ``None`` when the blob was written
    for other fields (a mapper of another saferoute version): planning then runs without
    them, slower but exact."""
    try:
        with zipfile.ZipFile(path) as zf:
            kinds = json.loads(np.load(io.BytesIO(zf.read("__kinds__.npy"))).tobytes())
            names = [f.name for f in dataclasses.fields(Landmarks)]
            if sorted(kinds) != sorted(names):
                raise ValueError(f"fields {sorted(kinds)} != {sorted(names)}")
            values: dict[str, Any] = {}
            for name in names:
                kind = kinds[name]
                if kind == "array":
                    values[name] = _mapped(path, zf, f"{name}.npy")
                    continue
                a = np.load(io.BytesIO(zf.read(f"{name}.npy")), allow_pickle=False)
                if kind == "tuple":
                    values[name] = tuple(int(v) for v in a)
                elif kind == "int":
                    values[name] = int(a)
                else:
                    values[name] = float(a)
        return Landmarks(**values)
    except (ValueError, KeyError, TypeError, OSError, zipfile.BadZipFile) as exc:
        log.warning("landmarks blob not usable (%s): planning without it", exc)
        return None


def landmarks_nbytes(height: int, width: int, count: int = LANDMARK_COUNT) -> int:
    """Size of a landmark table [bytes]: float32 per pixel per landmark."""
    return height * width * count * 4
