"""The checkpoint download against a local HTTP server (a thread on 127.0.0.1): resume after a cut, a
part left by an earlier run, a server without Range, a bad hash, an HTTP error, no network. Nothing
leaves this machine."""

from __future__ import annotations

import hashlib
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from sago_core.cli.main import main
from sago_core.errors import ModelError
from sago_core.segmenters.onnx import download as dl

DATA = bytes(range(256)) * 4096  # 1 MiB
SHA = hashlib.sha256(DATA).hexdigest()


class _Handler(BaseHTTPRequestHandler):
    data = DATA
    cut_after: list[int] = []  # one entry per request to cut: bytes sent before closing the connection
    ranges = True
    requests: list[str | None] = []

    def log_message(self, *args) -> None:  # keep the test output clean
        pass

    def do_GET(self) -> None:
        if self.path != "/ckpt.pt":
            self.send_error(404, "Not Found")
            return
        rng = self.headers.get("Range")
        type(self).requests.append(rng)
        start = int(rng.split("=")[1].split("-")[0]) if rng and self.ranges else 0
        if start >= len(self.data):
            self.send_response(416)
            self.end_headers()
            return
        body = self.data[start:]
        self.send_response(206 if start else 200)
        if start:
            self.send_header("Content-Range", f"bytes {start}-{len(self.data) - 1}/{len(self.data)}")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        cut = type(self).cut_after.pop(0) if type(self).cut_after else None
        self.wfile.write(body if cut is None else body[:cut])
        if cut is not None:
            self.wfile.flush()
            self.connection.shutdown(socket.SHUT_RDWR)  # the cable pulled mid-body
            self.close_connection = True


@pytest.fixture
def server():
    _Handler.cut_after, _Handler.requests, _Handler.ranges, _Handler.data = [], [], True, DATA
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()
    thread.join(5)


def _fetch(url, dest, **kw):
    lines: list[str] = []
    path = dl.fetch(url, dest, log=lines.append, timeout=5, chunk=65536, **kw)
    return path, lines


def test_resumes_after_a_cut_with_a_range_request(server, tmp_path):
    _Handler.cut_after = [300_000, 200_000]  # cut twice, then let it through
    path, lines = _fetch(server + "/ckpt.pt", tmp_path / "ckpt.pt", sha256=SHA, size=len(DATA))
    assert path.read_bytes() == DATA and not (tmp_path / "ckpt.pt.part").exists()
    assert _Handler.requests == [None, "bytes=300000-", "bytes=500000-"]
    assert sum("connection cut" in line for line in lines) == 2 and "SHA-256 verified" in lines[-1]


def test_resumes_a_part_left_by_an_earlier_run(server, tmp_path):
    (tmp_path / "ckpt.pt.part").write_bytes(DATA[:123_456])
    path, _ = _fetch(server + "/ckpt.pt", tmp_path / "ckpt.pt", sha256=SHA, size=len(DATA))
    assert path.read_bytes() == DATA and _Handler.requests == ["bytes=123456-"]


def test_gives_up_after_too_many_cuts_and_keeps_the_part(server, tmp_path):
    _Handler.cut_after = [100_000] * 10
    with pytest.raises(ModelError, match=r"connection cut 3 times.*run again to resume"):
        _fetch(server + "/ckpt.pt", tmp_path / "ckpt.pt", sha256=SHA, size=len(DATA), retries=2)
    assert (tmp_path / "ckpt.pt.part").stat().st_size == 300_000


def test_a_server_without_range_support_starts_over(server, tmp_path):
    _Handler.ranges = False
    (tmp_path / "ckpt.pt.part").write_bytes(DATA[:1000])
    path, lines = _fetch(server + "/ckpt.pt", tmp_path / "ckpt.pt", sha256=SHA, size=len(DATA))
    assert path.read_bytes() == DATA and any("does not resume" in line for line in lines)


def test_a_bad_hash_removes_the_download(server, tmp_path):
    with pytest.raises(ModelError, match=r"ckpt.pt: SHA-256 [0-9a-f]{64} does not match the published 0{64}; the download was removed"):
        _fetch(server + "/ckpt.pt", tmp_path / "ckpt.pt", sha256="0" * 64, size=len(DATA))
    assert list(tmp_path.iterdir()) == []


def test_a_wrong_size_is_refused(server, tmp_path):
    with pytest.raises(ModelError, match=r"got 1,048,576 bytes, expected 2,000,000"):
        _fetch(server + "/ckpt.pt", tmp_path / "ckpt.pt", size=2_000_000)


def test_a_verified_file_is_not_downloaded_again(server, tmp_path):
    _fetch(server + "/ckpt.pt", tmp_path / "ckpt.pt", sha256=SHA, size=len(DATA))
    _, lines = _fetch(server + "/ckpt.pt", tmp_path / "ckpt.pt", sha256=SHA, size=len(DATA))
    assert len(_Handler.requests) == 1 and "already downloaded and verified" in lines[0]


def test_http_error_and_no_network_are_one_line(server, tmp_path):
    with pytest.raises(ModelError, match=r"/missing.pt: HTTP 404"):
        _fetch(server + "/missing.pt", tmp_path / "x.pt")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ModelError, match=r"cannot reach the server .*check the network") as e:
        _fetch(f"http://127.0.0.1:{port}/ckpt.pt", tmp_path / "x.pt")
    assert "\n" not in str(e.value)


def test_the_official_checkpoints():
    assert set(dl.CHECKPOINTS) == {"tiny", "small", "base-plus", "large"}
    for c in dl.CHECKPOINTS.values():
        assert c.url == "https://dl.fbaipublicfiles.com/segment_anything_2/092824/" + c.file
        assert c.file.startswith("sam2.1_hiera_") and len(c.sha256) == 64 and c.bytes > 100_000_000


def test_cli_download_verifies_then_exports(server, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(dl, "BASE_URL", server + "/")
    monkeypatch.setitem(dl.CHECKPOINTS, "tiny", dl.Checkpoint("tiny", "ckpt.pt", len(DATA), SHA))
    _Handler.cut_after = [500_000]
    rc = main(["models", "sam2", "--download", "tiny", "--out", str(tmp_path / "m")])
    assert (tmp_path / "m" / "ckpt.pt").read_bytes() == DATA
    # These bytes are no checkpoint: the export that follows fails with one line (or asks for sam2).
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "not a readable SAM2 checkpoint" in err or "sam2 package" in err or "cannot tell" in err


def test_cli_without_sam2_keeps_the_download_and_names_the_install(server, tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setattr(dl, "BASE_URL", server + "/")
    monkeypatch.setitem(dl.CHECKPOINTS, "tiny", dl.Checkpoint("tiny", "ckpt.pt", len(DATA), SHA))
    monkeypatch.delitem(sys.modules, "sago_core.segmenters.onnx.sam2_export", raising=False)
    monkeypatch.setitem(sys.modules, "sam2", None)  # as if it were not installed
    assert main(["models", "sam2", "--download", "tiny", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "sam2 is missing" in err and "pip install --no-deps --no-build-isolation sam2" in err and "is kept" in err
    assert (tmp_path / "ckpt.pt").read_bytes() == DATA
