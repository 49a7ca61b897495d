"""Fetching the public data this project needs into the data root (the command: ``python -m
fgr2r.download``, :mod:`fgr2r.download`).

What is fetched, from where, and the sha256 every file must have, is listed in the package's
``fgr2r/data/manifest.json``:

* ``connectivity/``  Matterport3D navigation graphs (Matterport3DSimulator repository),
* ``R2R/``           Room-to-Room, the original release (Fine-Grained-R2R repository),
* ``FGR2R/``         Fine-Grained R2R (Fine-Grained-R2R repository),
* ``objects/``       REVERIE per-viewpoint object boxes, merged here into one file per scan,
* ``features/``      the ResNet-152 ImageNet feature TSV (only with ``--features``; ~3 GB zip).

Downloads resume: bytes go to ``<file>.part`` and a rerun continues it with an HTTP Range
request (restarting when the server ignores Range). Every finished file is checked against
its pinned sha256; a mismatch deletes the file and is an error. Files already present with
the right hash are not fetched again. ``--mirror URL`` (or ``$FGR2R_MIRROR``) fetches every
file from ``URL/<name>`` instead, where a mirror is laid out like a data root.

Only the standard library does the HTTP; ``tqdm`` draws progress bars when it is installed.
"""

from __future__ import annotations

import concurrent.futures
import fnmatch
import hashlib
import http.client
import json
import os
import shutil
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
import zipfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fgr2r.atomic import atomic_path, write_text
from fgr2r.paths import data_root, file_sha256

MANIFEST_PATH = Path(__file__).resolve().parent / "manifest.json"
MIRROR_ENV = "FGR2R_MIRROR"
NOT_PINNED = "not yet pinned"
# What a plain `python -m fgr2r.download` fetches; features are opt-in (several GB).
DEFAULT_GROUPS = ("connectivity", "R2R", "FGR2R", "objects")
KINDS = ("file", "merge_viewpoints", "zip_member")

CHUNK = 1 << 20
USER_AGENT = "fgr2r-download/0.1 (+python-urllib)"
# Only overload answers are worth retrying; a 404 or a refused connection will not change.
RETRY_STATUS = frozenset({429, 500, 502, 503, 504})

Log = Callable[[str], None]


class DownloadError(RuntimeError):
    """A download that cannot complete: the message is one line naming the URL and/or file."""


class HashMismatch(DownloadError):
    """The bytes arrived but are not the pinned ones (the file has been deleted)."""


@dataclass(frozen=True)
class Entry:
    """One manifest row: a file under the data root and where it comes from."""

    name: str                      # path under the data root, and under a mirror
    group: str                     # connectivity | R2R | FGR2R | objects | features
    url: str                       # official location ({viewpoint} template for merges)
    sha256: str | None = None      # of the downloaded bytes; None: not yet pinned
    size: int | None = None
    kind: str = "file"
    fallback_urls: tuple[str, ...] = ()
    viewpoints_from: str | None = None  # merge_viewpoints: connectivity file listing them
    archive: str | None = None          # zip_member: where the archive is downloaded
    member: str | None = None           # zip_member: file to extract from it
    note: str | None = None

    @property
    def pinned(self) -> bool:
        return self.sha256 is not None

    @property
    def fetched_name(self) -> str:
        """The path of the bytes that are downloaded and hashed (the archive for zips)."""
        return self.archive if self.kind == "zip_member" and self.archive else self.name


@dataclass
class Options:
    """Knobs shared by every fetch in one ``download`` call."""

    mirror: str | None = None
    timeout: float = 60.0
    retries: int = 3
    workers: int = 16
    progress: bool = True
    keep_archives: bool = False
    log: Log = field(default=lambda msg: print(msg, file=sys.stderr))


# --------------------------------------------------------------------------- manifest

def load_manifest(manifest: Mapping[str, Any] | str | os.PathLike | None = None) -> list[Entry]:
    """Parse a manifest (a dict, a path, or ``None`` for the packaged one) into entries."""
    if manifest is None or isinstance(manifest, (str, os.PathLike)):
        path = Path(manifest) if manifest is not None else MANIFEST_PATH
        try:
            manifest = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise DownloadError(f"cannot read manifest {path}: {exc}") from None
    entries = []
    for i, row in enumerate(manifest.get("files", [])):
        try:
            entry = Entry(
                name=row["name"], group=row["group"], url=row["url"],
                sha256=row.get("sha256"), size=row.get("size"), kind=row.get("kind", "file"),
                fallback_urls=tuple(row.get("fallback_urls", ())),
                viewpoints_from=row.get("viewpoints_from"), archive=row.get("archive"),
                member=row.get("member"), note=row.get("note"))
        except KeyError as exc:
            raise DownloadError(f"manifest entry {i} lacks field {exc}") from None
        if entry.kind not in KINDS:
            raise DownloadError(f"manifest entry {entry.name}: unknown kind {entry.kind!r}")
        if entry.kind == "merge_viewpoints" and not entry.viewpoints_from:
            raise DownloadError(f"manifest entry {entry.name}: merge needs 'viewpoints_from'")
        if entry.kind == "zip_member" and not (entry.archive and entry.member):
            raise DownloadError(f"manifest entry {entry.name}: zip needs 'archive' and 'member'")
        entries.append(entry)
    return entries


def select(entries: Sequence[Entry], only: Iterable[str] | None = None, *,
           features: bool = False, objects: bool = True) -> list[Entry]:
    """The entries to fetch, in manifest order, dependencies included.

    ``only`` items match a group (``R2R``), a file name (``R2R/R2R_train.json``) or a
    shell pattern over names (``objects/17DRP*``); without it the default groups are used
    (without ``objects`` when ``objects`` is false). ``features`` adds the feature archive.
    """
    if only:
        chosen: set[str] = set()
        for pattern in only:
            hits = {e.name for e in entries
                    if e.group.lower() == pattern.lower() or fnmatch.fnmatchcase(e.name, pattern)}
            if not hits:
                groups = sorted({e.group for e in entries})
                raise DownloadError(f"--only {pattern}: matches no file or group (groups: "
                                    f"{', '.join(groups)})")
            chosen |= hits
        # --features stays additive, so `--only R2R --features` means both.
        chosen |= {e.name for e in entries if features and e.group == "features"}
    else:
        groups = set(DEFAULT_GROUPS) - ({"objects"} if not objects else set())
        groups |= {"features"} if features else set()
        chosen = {e.name for e in entries if e.group in groups}
    # A merge needs its connectivity file for the viewpoint list, so pull that in too.
    chosen |= {e.viewpoints_from for e in entries if e.name in chosen and e.viewpoints_from}
    return [e for e in entries if e.name in chosen]


# --------------------------------------------------------------------------- progress

class _PlainBar:
    """Stand-in for tqdm when it is not installed: a line every 10% at most."""

    def __init__(self, total: int | None, desc: str, log: Log):
        self.total, self.desc, self.log, self.n, self.shown = total, desc, log, 0, -1

    def update(self, n: int) -> None:
        self.n += n
        if self.total:
            tenth = 10 * self.n // self.total
            if tenth > self.shown:
                self.shown = tenth
                self.log(f"{self.desc}: {10 * tenth}%")

    def close(self) -> None:
        pass


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _bar(total: int | None, desc: str, unit: str, opts: Options) -> Any:
    if not opts.progress:
        return _NoBar()
    try:  # imported lazily: tqdm is optional, and absent on minimal installs
        from tqdm import tqdm
    except ImportError:
        return _PlainBar(total, desc, opts.log)
    return tqdm(total=total, desc=desc, unit=unit, unit_scale=unit == "B", unit_divisor=1024,
                leave=False, file=sys.stderr)


# --------------------------------------------------------------------------- hashing

sha256_file = file_sha256  # the name this module and its tests use


def _check_hash(path: Path, actual: str, entry: Entry) -> None:
    """Raise (and delete ``path``) when ``actual`` is not the pinned hash."""
    if entry.pinned and actual != entry.sha256:
        path.unlink(missing_ok=True)
        raise HashMismatch(f"sha256 mismatch for {entry.fetched_name}: expected {entry.sha256}, "
                            f"got {actual}; the bad file was deleted, rerun to fetch it again")


def _is_good(path: Path, entry: Entry) -> bool:
    """Present with the pinned hash (or present at all, when nothing is pinned)."""
    if not path.is_file():
        return False
    if not entry.pinned:
        return True
    if entry.size is not None and path.stat().st_size != entry.size:
        return False  # cheap reject before hashing
    return sha256_file(path) == entry.sha256


# --------------------------------------------------------------------------- HTTP

class _Transient(Exception):
    """A failure worth retrying (overload, dropped connection); the .part is kept."""


class _RangeRefused(Exception):
    """HTTP 416: nothing lies past the requested offset. ``total`` is the file size, if sent."""

    def __init__(self, total: int | None):
        super().__init__(total)
        self.total = total


def _open(url: str, offset: int, opts: Options, name: str) -> Any:
    """Open ``url`` (from byte ``offset``); HTTP and network failures become one-line errors."""
    request = urllib.request.Request(url, headers={"User-Agent": USER_AGENT})
    if offset:
        # add_header (not add_unredirected_header) so the Range survives redirects.
        request.add_header("Range", f"bytes={offset}-")
    try:
        return urllib.request.urlopen(request, timeout=opts.timeout)
    except urllib.error.HTTPError as exc:
        exc.close()
        if exc.code in RETRY_STATUS:
            raise _Transient(f"HTTP {exc.code} {exc.reason} from {url} (for {name})") from None
        if exc.code == 416 and offset:
            # "bytes */TOTAL": lets the caller tell a finished .part from a stale one.
            total = exc.headers.get("Content-Range", "").rpartition("/")[2]
            raise _RangeRefused(int(total) if total.isdigit() else None) from None
        raise DownloadError(f"HTTP {exc.code} {exc.reason}: {url} (for {name})") from None
    except urllib.error.URLError as exc:
        if isinstance(exc.reason, TimeoutError):
            raise _Transient(f"timed out connecting to {url} (for {name})") from None
        raise DownloadError(f"cannot reach {url} (for {name}): {exc.reason}") from None
    except (TimeoutError, OSError, http.client.HTTPException) as exc:
        raise _Transient(f"connection to {url} failed (for {name}): {exc}") from None


def _resume_offset(response: Any, offset: int) -> int:
    """Where the body starts: ``offset`` for a matching 206, 0 when the server sent it all."""
    if offset and response.status == 206:
        content_range = response.headers.get("Content-Range", "")
        if content_range.startswith(f"bytes {offset}-"):
            return offset
    return 0


def _body_total(response: Any, start: int) -> int | None:
    length = response.headers.get("Content-Length")
    return start + int(length) if length and length.isdigit() else None


def _fetch_once(url: str, dest: Path, entry: Entry, opts: Options) -> None:
    """One attempt at ``url`` -> ``dest``, continuing ``dest.part`` when there is one."""
    part = dest.with_name(dest.name + ".part")
    offset = part.stat().st_size if part.exists() else 0
    if entry.size is not None and offset > entry.size:
        part.unlink()  # longer than the pinned file: garbage, start over
        offset = 0
    if entry.size is not None and offset and offset == entry.size:
        _finish(part, dest, sha256_file(part), entry, opts)  # complete but never renamed
        return
    try:
        response = _open(url, offset, opts, entry.fetched_name)
    except _RangeRefused as refused:
        if refused.total == offset:  # the .part already holds the whole file
            _finish(part, dest, sha256_file(part), entry, opts)
            return
        part.unlink()  # the remote file is shorter than our .part: it is stale
        raise _Transient(f"{url} refused to resume {entry.fetched_name}; restarting") from None
    with response:
        start = _resume_offset(response, offset)
        if offset and not start:
            opts.log(f"{entry.fetched_name}: server ignored the Range request, restarting")
        digest = hashlib.sha256()
        if start:
            with open(part, "rb") as f:  # the kept bytes count towards the hash too
                while block := f.read(CHUNK):
                    digest.update(block)
        total = _body_total(response, start) or entry.size
        written = start
        bar = _bar(total, entry.fetched_name, "B", opts)
        bar.update(start)
        try:
            with open(part, "ab" if start else "wb") as out:
                while block := response.read(CHUNK):
                    out.write(block)
                    digest.update(block)
                    written += len(block)
                    bar.update(len(block))
        except (TimeoutError, OSError, http.client.HTTPException) as exc:
            raise _Transient(f"connection lost after {written} bytes of {url} "
                             f"(for {entry.fetched_name}): {exc}") from None
        finally:
            bar.close()
    if total is not None and written < total:
        raise _Transient(f"{url} ended after {written} of {total} bytes (for {entry.fetched_name})")
    _finish(part, dest, digest.hexdigest(), entry, opts)


def _finish(part: Path, dest: Path, actual: str, entry: Entry, opts: Options) -> None:
    _check_hash(part, actual, entry)
    if not entry.pinned:
        opts.log(f"warning: {NOT_PINNED}: {entry.fetched_name} (sha256 {actual}, not verified)")
    os.replace(part, dest)


def _with_retries(what: Callable[[], Any], opts: Options) -> Any:
    """Run ``what`` again after transient failures, backing off; resumes keep earlier bytes."""
    for attempt in range(opts.retries + 1):
        try:
            return what()
        except _Transient as exc:
            if attempt == opts.retries:
                raise DownloadError(f"{exc} (gave up after {attempt + 1} tries; "
                                    "rerun to resume)") from None
            time.sleep(min(2 ** attempt, 30))
    raise AssertionError("unreachable")


def _fetch_file(urls: Sequence[str], dest: Path, entry: Entry, opts: Options) -> None:
    """Fetch ``entry`` into ``dest`` from the first of ``urls`` that works."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    failures = []
    for url in urls:
        try:
            _with_retries(lambda: _fetch_once(url, dest, entry, opts), opts)
            return
        except HashMismatch:
            raise  # the bytes arrived and are wrong: another URL would only hide that
        except DownloadError as exc:
            failures.append(str(exc))
    raise DownloadError("; ".join(failures))


def _get_small(url: str, name: str, opts: Options) -> bytes:
    """A whole small file in memory (per-viewpoint JSON); no .part needed."""
    def attempt() -> bytes:
        with _open(url, 0, opts, name) as response:
            try:
                return response.read()
            except (TimeoutError, OSError, http.client.HTTPException) as exc:
                raise _Transient(f"connection lost reading {url} (for {name}): {exc}") from None
    return _with_retries(attempt, opts)


# --------------------------------------------------------------------------- kinds

def _mirror_url(mirror: str, name: str) -> str:
    return mirror.rstrip("/") + "/" + urllib.parse.quote(name)


def _included_viewpoints(connectivity: Path) -> list[str]:
    """The viewpoints a scan's objects file covers: those the simulator includes."""
    try:
        nodes = json.loads(connectivity.read_text())
    except (OSError, ValueError) as exc:
        raise DownloadError(f"cannot read {connectivity} for the viewpoint list: {exc}") from None
    return [node["image_id"] for node in nodes if node.get("included")]


def merge_viewpoint_files(parts: Iterable[Mapping[str, Any]]) -> bytes:
    """Merge REVERIE per-viewpoint BBox dicts into the per-scan objects file.

    Written with sorted keys and no spaces, the exact bytes the pinned hashes were taken
    from, so the same content always yields the same sha256.
    """
    merged: dict[str, Any] = {}
    for part in parts:
        merged.update(part)
    return json.dumps(merged, sort_keys=True, separators=(",", ":")).encode()


def _fetch_merged(entry: Entry, root: Path, opts: Options) -> None:
    """Download every viewpoint file of one scan and merge them into ``entry.name``.

    Viewpoint files land in ``<name>.parts/`` first, so an interrupted scan resumes with
    the viewpoints it still lacks.
    """
    dest = root / entry.name
    stage = dest.with_name(dest.name + ".parts")
    stage.mkdir(parents=True, exist_ok=True)
    viewpoints = _included_viewpoints(root / str(entry.viewpoints_from))

    def fetch(viewpoint: str) -> None:
        target = stage / f"{viewpoint}.json"
        if target.is_file():
            return
        url = entry.url.format(viewpoint=viewpoint)
        raw = _get_small(url, entry.name, opts)
        try:
            if viewpoint not in json.loads(raw):
                raise ValueError(f"no key {viewpoint}")
        except ValueError as exc:
            raise DownloadError(f"{url} (for {entry.name}) is not a viewpoint BBox file: "
                                f"{exc}") from None
        with atomic_path(target) as tmp:  # a half-written file never looks done
            tmp.write_bytes(raw)

    bar = _bar(len(viewpoints), entry.name, "vp", opts)
    pool = concurrent.futures.ThreadPoolExecutor(max(1, opts.workers))
    try:
        for future in concurrent.futures.as_completed([pool.submit(fetch, v) for v in viewpoints]):
            future.result()
            bar.update(1)
    finally:
        # On the first failure (or Ctrl-C) drop the queued viewpoints instead of fetching on.
        pool.shutdown(wait=True, cancel_futures=True)
        bar.close()
    data = merge_viewpoint_files(json.loads((stage / f"{v}.json").read_bytes()) for v in viewpoints)
    part = dest.with_name(dest.name + ".part")
    part.write_bytes(data)
    _finish(part, dest, hashlib.sha256(data).hexdigest(), entry, opts)
    shutil.rmtree(stage)


def _extract(entry: Entry, archive: Path, dest: Path, opts: Options) -> None:
    """Stream ``entry.member`` out of ``archive`` into ``dest`` (via ``.part``)."""
    part = dest.with_name(dest.name + ".part")
    try:
        with zipfile.ZipFile(archive) as zf:
            names = [n for n in zf.namelist() if n == entry.member or Path(n).name == entry.member]
            if not names:
                raise DownloadError(f"{archive} has no member {entry.member} (for {entry.name})")
            opts.log(f"extracting {names[0]} from {archive.name}")
            with zf.open(names[0]) as src, open(part, "wb") as out:
                shutil.copyfileobj(src, out, CHUNK)
    except zipfile.BadZipFile:
        # Typically an HTML page instead of the archive; drop it so a rerun fetches afresh.
        archive.unlink(missing_ok=True)
        raise DownloadError(f"{entry.url} did not give a zip archive (for {entry.name}); "
                            "deleted it, rerun to try again") from None
    os.replace(part, dest)
    if not opts.keep_archives:
        archive.unlink()


def fetch_entry(entry: Entry, root: Path, opts: Options) -> str:
    """Bring one entry up to date under ``root``; returns what happened, for the summary."""
    dest = root / entry.name
    if entry.kind == "zip_member":
        if dest.is_file():
            return "present"  # the archive is gone after extraction; the member is the proof
        archive = root / entry.fetched_name
        if not _is_good(archive, entry):
            urls = [_mirror_url(opts.mirror, entry.fetched_name)] if opts.mirror else \
                [entry.url, *entry.fallback_urls]
            _fetch_file(urls, archive, entry, opts)
        _extract(entry, archive, dest, opts)
        return "fetched"
    if _is_good(dest, entry):
        if not entry.pinned:
            opts.log(f"warning: {NOT_PINNED}: {entry.name} (present, not verified)")
        return "present"
    if dest.exists():
        opts.log(f"{entry.name}: present but its sha256 is not the pinned one, fetching again")
    if opts.mirror:
        # A mirror is laid out like a data root, so it serves merged objects files directly.
        _fetch_file([_mirror_url(opts.mirror, entry.name)], dest, entry, opts)
    elif entry.kind == "merge_viewpoints":
        _fetch_merged(entry, root, opts)
    else:
        _fetch_file([entry.url, *entry.fallback_urls], dest, entry, opts)
    return "fetched"


# --------------------------------------------------------------------------- API

def download(names: Iterable[str] | None = None, data_dir: str | os.PathLike | None = None,
             mirror: str | None = None, *,
             manifest: Mapping[str, Any] | str | os.PathLike | None = None,
             features: bool = False, objects: bool = True, workers: int = 16,
             timeout: float = 60.0, retries: int = 3, progress: bool = True,
             keep_archives: bool = False, log: Log | None = None) -> list[Path]:
    """Fetch the selected files into the data root; returns their paths.

    ``names``: groups, file names or patterns (see :func:`select`); ``None`` for the default
    set (plus ``features`` / minus ``objects``). ``mirror`` (else ``$FGR2R_MIRROR``) replaces
    every official URL by ``mirror/<name>``. Raises :class:`DownloadError` on any failure.
    """
    opts = Options(mirror=mirror or os.environ.get(MIRROR_ENV) or None, timeout=timeout,
                   retries=retries, workers=workers, progress=progress,
                   keep_archives=keep_archives)
    if log is not None:
        opts.log = log
    root = data_root(data_dir)
    chosen = select(load_manifest(manifest), names, features=features, objects=objects)
    counts = {"present": 0, "fetched": 0}
    for entry in chosen:
        counts[fetch_entry(entry, root, opts)] += 1
    opts.log(f"{root}: {counts['fetched']} fetched, {counts['present']} already present")
    return [root / e.name for e in chosen]


def status(entry: Entry, root: Path) -> str:
    """``ok``, ``unpinned`` (present, nothing to check against), ``bad-hash`` or ``missing``."""
    path = root / entry.name
    if not path.is_file():
        return "missing"
    if entry.kind == "zip_member" or not entry.pinned:
        return "unpinned"
    return "ok" if _is_good(path, entry) else "bad-hash"


def pin(manifest_path: str | os.PathLike, source_dir: str | os.PathLike) -> int:
    """Maintainers: write sha256/size of every file ``source_dir`` holds into the manifest.

    For when a file that is "not yet pinned" becomes available (e.g. ``FGR2R_train.json``,
    or the feature zip). Returns how many entries changed.
    """
    path, source = Path(manifest_path), Path(source_dir)
    manifest = json.loads(path.read_text())
    changed = 0
    for row in manifest["files"]:
        fetched = row.get("archive") if row.get("kind") == "zip_member" else None
        local = source / (fetched or row["name"])
        if local.is_file():
            sha, size = sha256_file(local), local.stat().st_size
            if (row.get("sha256"), row.get("size")) != (sha, size):
                row.update(sha256=sha, size=size)
                row.pop("note", None)
                changed += 1
    write_text(path, json.dumps(manifest, indent=1) + "\n")
    return changed
