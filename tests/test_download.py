"""Tests for ``fgr2r.download``: against a local HTTP server with Range support, never the network.

The server runs in a thread on 127.0.0.1 (port 0) and serves files the tests write in
``tmp_path``; it records every request so a test can see what was (not) fetched and whether
a Range header was sent. One ``realdata`` test checks the shipped manifest's pins against
the real files in ``../shared/data`` (or ``$FGR2R_DATA``).
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from fgr2r.data import download as dl
from fgr2r.download import main as download_main

REPO_ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- local server

@dataclass
class Served:
    """The running server: its base URL and the requests it saw as (path, Range header)."""

    url: str
    root: Path
    requests: list[tuple[str, str | None]] = field(default_factory=list)
    honour_range: bool = True

    def paths(self) -> list[str]:
        return [path for path, _ in self.requests]


def _handler(served: Served) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
            rng = self.headers.get("Range")
            served.requests.append((self.path, rng))
            target = served.root / self.path.lstrip("/")
            if not target.is_file():
                self.send_error(404, "Not Found")
                return
            body = target.read_bytes()
            start = 0
            if rng and served.honour_range and rng.startswith("bytes=") and rng.endswith("-"):
                start = int(rng[len("bytes="):-1])
                if start >= len(body):
                    self.send_response(416)
                    self.send_header("Content-Range", f"bytes */{len(body)}")
                    self.send_header("Content-Length", "0")
                    self.end_headers()
                    return
                self.send_response(206)
                self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
            else:
                self.send_response(200)
            self.send_header("Content-Length", str(len(body) - start))
            self.end_headers()
            self.wfile.write(body[start:])

        def log_message(self, *args: object) -> None:  # keep pytest output clean
            pass

    return Handler


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Served]:
    root = tmp_path / "remote"
    root.mkdir()
    served = Served(url="", root=root)
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _handler(served))
    served.url = f"http://127.0.0.1:{httpd.server_address[1]}"
    # A short poll interval keeps shutdown (and so each test) fast.
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.01},
                              daemon=True)
    thread.start()
    yield served
    httpd.shutdown()
    httpd.server_close()
    thread.join()


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _put(served: Served, name: str, data: bytes) -> str:
    """Serve ``data`` at ``/name``; returns its URL."""
    path = served.root / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return f"{served.url}/{name}"


def _manifest(*rows: dict) -> dict:
    return {"format": 1, "files": list(rows)}


def _row(name: str, url: str, data: bytes | None, group: str = "R2R", **extra: object) -> dict:
    pins = {"sha256": _sha(data), "size": len(data)} if data is not None else \
        {"sha256": None, "size": None, "note": dl.NOT_PINNED}
    return {"name": name, "group": group, "url": url, **pins, **extra}


def _get(served: Served, manifest: dict, data_dir: Path, **kwargs: object) -> list[str]:
    """Run a download quietly; returns the log lines."""
    lines: list[str] = []
    dl.download(None, data_dir, manifest=manifest, progress=False, retries=0,
                log=lines.append, **kwargs)
    return lines


PAYLOAD = os.urandom(3 * 1024 * 1024 + 123)  # several chunks, not a multiple of the chunk size


# --------------------------------------------------------------------------- behaviour

def test_downloads_and_verifies(server: Served, tmp_path: Path) -> None:
    url = _put(server, "a/R2R_train.json", PAYLOAD)
    data_dir = tmp_path / "data"
    _get(server, _manifest(_row("R2R/R2R_train.json", url, PAYLOAD)), data_dir)
    out = data_dir / "R2R" / "R2R_train.json"
    assert out.read_bytes() == PAYLOAD
    assert dl.sha256_file(out) == _sha(PAYLOAD)
    assert not (data_dir / "R2R" / "R2R_train.json.part").exists()


def test_resumes_partial_download_with_range(server: Served, tmp_path: Path) -> None:
    url = _put(server, "R2R_val_seen.json", PAYLOAD)
    data_dir = tmp_path / "data"
    part = data_dir / "R2R" / "R2R_val_seen.json.part"
    part.parent.mkdir(parents=True)
    part.write_bytes(PAYLOAD[:1_000_000])  # as left by an interrupted run
    _get(server, _manifest(_row("R2R/R2R_val_seen.json", url, PAYLOAD)), data_dir)
    assert (data_dir / "R2R" / "R2R_val_seen.json").read_bytes() == PAYLOAD
    assert server.requests == [("/R2R_val_seen.json", "bytes=1000000-")]
    assert not part.exists()


def test_restarts_when_server_ignores_range(server: Served, tmp_path: Path) -> None:
    server.honour_range = False
    url = _put(server, "x.json", PAYLOAD)
    data_dir = tmp_path / "data"
    part = data_dir / "R2R" / "x.json.part"
    part.parent.mkdir(parents=True)
    part.write_bytes(b"garbage that must not be kept")
    lines = _get(server, _manifest(_row("R2R/x.json", url, PAYLOAD)), data_dir)
    assert (data_dir / "R2R" / "x.json").read_bytes() == PAYLOAD
    assert any("ignored the Range" in line for line in lines)


def test_wrong_hash_is_rejected_and_deleted(server: Served, tmp_path: Path) -> None:
    url = _put(server, "FGR2R_val_seen.json", PAYLOAD)
    row = _row("FGR2R/FGR2R_val_seen.json", url, PAYLOAD, group="FGR2R")
    row["sha256"] = "0" * 64
    data_dir = tmp_path / "data"
    with pytest.raises(dl.DownloadError) as err:
        _get(server, _manifest(row), data_dir)
    message = str(err.value)
    assert "FGR2R/FGR2R_val_seen.json" in message
    assert "0" * 64 in message and _sha(PAYLOAD) in message
    assert not (data_dir / "FGR2R" / "FGR2R_val_seen.json").exists()
    assert not (data_dir / "FGR2R" / "FGR2R_val_seen.json.part").exists()


def test_present_good_file_is_not_fetched_again(server: Served, tmp_path: Path) -> None:
    url = _put(server, "R2R_test.json", PAYLOAD)
    data_dir = tmp_path / "data"
    (data_dir / "R2R").mkdir(parents=True)
    (data_dir / "R2R" / "R2R_test.json").write_bytes(PAYLOAD)
    lines = _get(server, _manifest(_row("R2R/R2R_test.json", url, PAYLOAD)), data_dir)
    assert server.requests == []
    assert "0 fetched, 1 already present" in lines[-1]


def test_present_bad_file_is_replaced(server: Served, tmp_path: Path) -> None:
    url = _put(server, "R2R_test.json", PAYLOAD)
    data_dir = tmp_path / "data"
    (data_dir / "R2R").mkdir(parents=True)
    (data_dir / "R2R" / "R2R_test.json").write_bytes(b"stale")
    _get(server, _manifest(_row("R2R/R2R_test.json", url, PAYLOAD)), data_dir)
    assert (data_dir / "R2R" / "R2R_test.json").read_bytes() == PAYLOAD


def test_404_is_a_clear_error(server: Served, tmp_path: Path,
                              capsys: pytest.CaptureFixture) -> None:
    missing = f"{server.url}/nowhere/R2R_train.json"
    manifest = _manifest(_row("R2R/R2R_train.json", missing, PAYLOAD))
    with pytest.raises(dl.DownloadError, match="HTTP 404") as err:
        _get(server, manifest, tmp_path / "data")
    assert missing in str(err.value) and "R2R/R2R_train.json" in str(err.value)

    # The CLI says it in one line, with a non-zero exit and no traceback.
    path = tmp_path / "manifest.json"
    path.write_text(json.dumps(manifest))
    code = download_main(["--manifest", str(path), "--data-dir", str(tmp_path / "data"),
                    "--no-progress"])
    stderr = capsys.readouterr().err.strip().splitlines()
    assert code != 0
    assert len(stderr) == 1 and stderr[0].startswith("error: HTTP 404") and missing in stderr[0]
    assert "Traceback" not in "\n".join(stderr)


def test_unreachable_server_is_a_clear_error(tmp_path: Path) -> None:
    import socket

    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    url = f"http://127.0.0.1:{port}/R2R_train.json"
    with pytest.raises(dl.DownloadError, match="cannot reach") as err:
        dl.download(None, tmp_path, manifest=_manifest(_row("R2R/R2R_train.json", url, PAYLOAD)),
                    progress=False, retries=0, log=lambda _: None)
    assert url in str(err.value)


def test_fallback_url_is_tried(server: Served, tmp_path: Path) -> None:
    good = _put(server, "mirror2/R2R_train.json", PAYLOAD)
    row = _row("R2R/R2R_train.json", f"{server.url}/gone.json", PAYLOAD, fallback_urls=[good])
    _get(server, _manifest(row), tmp_path / "data")
    assert (tmp_path / "data" / "R2R" / "R2R_train.json").read_bytes() == PAYLOAD
    assert server.paths() == ["/gone.json", "/mirror2/R2R_train.json"]


def test_unpinned_file_warns(server: Served, tmp_path: Path) -> None:
    url = _put(server, "FGR2R_train.json", b"[]")
    lines = _get(server, _manifest(_row("FGR2R/FGR2R_train.json", url, None, group="FGR2R")),
                 tmp_path / "data")
    assert (tmp_path / "data" / "FGR2R" / "FGR2R_train.json").read_bytes() == b"[]"
    assert any(f"{dl.NOT_PINNED}: FGR2R/FGR2R_train.json" in line for line in lines)


def test_mirror_replaces_official_urls(server: Served, tmp_path: Path) -> None:
    _put(server, "connectivity/scans.txt", b"scanA\n")
    row = _row("connectivity/scans.txt", "https://example.invalid/scans.txt", b"scanA\n",
               group="connectivity")
    _get(server, _manifest(row), tmp_path / "data", mirror=server.url + "/")
    assert (tmp_path / "data" / "connectivity" / "scans.txt").read_bytes() == b"scanA\n"
    assert server.paths() == ["/connectivity/scans.txt"]


def test_objects_are_merged_from_viewpoint_files(server: Served, tmp_path: Path) -> None:
    nodes = [{"image_id": "vp1", "included": True}, {"image_id": "vp2", "included": True},
             {"image_id": "vp3", "included": False}]
    conn = json.dumps(nodes).encode()
    boxes = {"vp1": {"7": {"visible_pos": [1], "name": "chair", "bbox2d": [[0, 0, 5, 5]]}},
             "vp2": {}}
    for vp, objs in boxes.items():  # REVERIE layout: one indented file per viewpoint
        _put(server, f"BBox/scanA_{vp}.json", json.dumps({vp: objs}, indent=2).encode())
    merged = json.dumps(boxes, sort_keys=True, separators=(",", ":")).encode()
    manifest = _manifest(
        _row("connectivity/scanA_connectivity.json", _put(server, "c/scanA.json", conn), conn,
             group="connectivity"),
        _row("objects/scanA_objects.json", f"{server.url}/BBox/scanA_{{viewpoint}}.json", merged,
             group="objects", kind="merge_viewpoints",
             viewpoints_from="connectivity/scanA_connectivity.json"))
    data_dir = tmp_path / "data"
    dl.download(["objects"], data_dir, manifest=manifest, progress=False, retries=0,
                log=lambda _: None)
    out = data_dir / "objects" / "scanA_objects.json"
    assert out.read_bytes() == merged
    assert json.loads(out.read_bytes())["vp1"]["7"]["name"] == "chair"
    assert "/BBox/scanA_vp3.json" not in server.paths()  # excluded viewpoints have no file
    assert not (data_dir / "objects" / "scanA_objects.json.parts").exists()


def test_features_zip_is_extracted(server: Served, tmp_path: Path) -> None:
    archive = tmp_path / "feat.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("ResNet-152-imagenet.tsv", "scan\tviewpoint\n")
    data = archive.read_bytes()
    row = _row("features/ResNet-152-imagenet.tsv", _put(server, "f.zip", data), data,
               group="features", kind="zip_member", archive="features/ResNet-152-imagenet.zip",
               member="ResNet-152-imagenet.tsv")
    data_dir = tmp_path / "data"
    _get(server, _manifest(row), data_dir)  # features are opt-in ...
    assert server.requests == []
    _get(server, _manifest(row), data_dir, features=True)  # ... and fetched when asked for
    assert (data_dir / "features" / "ResNet-152-imagenet.tsv").read_text() == "scan\tviewpoint\n"
    assert not (data_dir / "features" / "ResNet-152-imagenet.zip").exists()


def test_only_selects_and_rejects_unknown_names() -> None:
    entries = dl.load_manifest()
    names = [e.name for e in dl.select(entries, ["objects/17DRP5sb8fy_objects.json"])]
    # the merge needs its scan's graph for the viewpoint list
    assert names == ["connectivity/17DRP5sb8fy_connectivity.json",
                     "objects/17DRP5sb8fy_objects.json"]
    assert {e.group for e in dl.select(entries, ["R2R"])} == {"R2R"}
    assert not any(e.group == "features" for e in dl.select(entries))
    assert not any(e.group == "objects" for e in dl.select(entries, objects=False))
    assert {e.group for e in dl.select(entries, ["R2R"], features=True)} == {"R2R", "features"}
    with pytest.raises(dl.DownloadError, match="matches no file"):
        dl.select(entries, ["nonsense"])


# --------------------------------------------------------------------------- shipped manifest

def _real_data_root() -> Path:
    return Path(os.environ.get("FGR2R_DATA", REPO_ROOT.parent / "shared" / "data"))


@pytest.mark.realdata
def test_shipped_manifest_matches_real_data(real_root) -> None:
    root = real_root  # the fixture fails under CI when the data is missing, skips elsewhere
    manifest = json.loads(dl.MANIFEST_PATH.read_text())
    entries = dl.load_manifest(manifest)
    assert len({e.name for e in entries}) == len(entries)
    for entry in entries:
        assert entry.url.startswith("https://"), entry.name
        path = root / entry.fetched_name
        if entry.pinned:
            assert path.is_file(), f"{entry.name} is pinned but not in {root}"
            assert path.stat().st_size == entry.size, entry.name
            assert dl.sha256_file(path) == entry.sha256, entry.name
        else:
            assert entry.note == dl.NOT_PINNED, entry.name
            assert not path.is_file(), f"{entry.name} is in {root} but not pinned"
    scans = (root / "connectivity" / "scans.txt").read_text().split()
    names = {e.name for e in entries}
    for scan in scans:
        assert f"connectivity/{scan}_connectivity.json" in names
        assert f"objects/{scan}_objects.json" in names
