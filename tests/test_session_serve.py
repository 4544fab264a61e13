"""``sago serve``: arguments, loopback by default, a served page, clean errors for bad files."""

from __future__ import annotations

import argparse
import socket
import urllib.request

import numpy as np
import pytest

from app.cli import build_app
from sago_core.cli.main import build_parser, main
from sago_core.scene.io import save_scene
from sago_core.scene.model import GaussianScene


def small_scene(n: int = 200) -> GaussianScene:
    rng = np.random.default_rng(0)
    return GaussianScene(
        means=rng.normal(size=(n, 3)),
        quats=rng.normal(size=(n, 4)),
        log_scales=np.full((n, 3), -3.0),
        opacity_logits=np.zeros(n),
        sh=rng.normal(size=(n, 4, 3)),
    )


def test_serve_arguments_default_to_loopback_and_the_demo():
    args = build_parser().parse_args(["serve"])
    assert args.scene is None and args.host == "127.0.0.1" and args.port == 8080 and args.models is None
    args = build_parser().parse_args(["serve", "x.ply", "--host", "0.0.0.0", "--port", "9000", "--up", "+z"])
    assert str(args.scene) == "x.ply" and args.host == "0.0.0.0" and args.port == 9000 and args.up == "+z"


def test_serve_bad_scene_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"not a scene at all")
    assert main(["serve", str(bad), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sago: error: ") and "bad.ply" in err and len(err.strip().splitlines()) == 1


def test_served_page_and_port_released_after_stop(tmp_path):
    path = tmp_path / "small.ply"
    save_scene(small_scene(), path)
    args = argparse.Namespace(scene=path, host="127.0.0.1", port=0, models=None, up="+z", max_splats=50, max_upload_mb=1)
    app = build_app(args)
    port = app.server.get_port()
    try:
        assert app.url == f"http://127.0.0.1:{port}"
        with urllib.request.urlopen(app.url, timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read(2000).lower()
        np.testing.assert_allclose(app.options.up, [0, 0, 1])
        state = app.session.state
        assert app.nodes.splat_counts(state) == (200, 200)  # no splat-view tab yet: nothing cut for one
        app.nodes.cut_chunks(state)
        assert app.nodes.splat_counts(state) == (50, 200)  # decimated for the browser, counted for the user
    finally:
        app.stop()
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # ignore TIME_WAIT; fails if still listening
        s.bind(("127.0.0.1", port))
        s.listen()


def test_up_is_estimated_when_not_given(tmp_path):
    path = tmp_path / "small.ply"
    save_scene(small_scene(), path)
    app = build_app(argparse.Namespace(scene=path, host="127.0.0.1", port=0, models=None, up=None, max_splats=50, max_upload_mb=1))
    try:
        assert app.options.up.shape == (3,) and abs(np.linalg.norm(app.options.up) - 1) < 1e-6
        np.testing.assert_array_equal(app.session.up, app.options.up)
    finally:
        app.stop()


@pytest.mark.parametrize("flag", ["--max-splats", "--max-upload-mb"])
def test_size_limits_are_integers(flag):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["serve", flag, "lots"])
