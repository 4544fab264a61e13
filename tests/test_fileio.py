"""``atomic_write``: all or nothing, and files get the umask's mode (not ``mkstemp``'s private 0600)."""

from __future__ import annotations

import json
import os
import stat
import threading

import pytest

from _formats_factory import random_scene
from sago_core.cli.main import main
from sago_core.fileio import atomic_write, atomic_write_bytes, current_umask
from sago_core.scene.io import save_scene
from sago_core.scene.synthetic import make_scene

pytestmark = pytest.mark.skipif(os.name != "posix", reason="file modes and umask are POSIX")


@pytest.fixture()
def umask():
    """``umask(value)`` sets the process umask for the test; the old one comes back afterwards."""
    old = os.umask(0o022)
    os.umask(old)
    yield lambda value: os.umask(value)
    os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_current_umask_reads_without_changing_it(umask):
    umask(0o027)
    assert current_umask() == 0o027
    assert current_umask() == 0o027
    umask(0o002)
    assert current_umask() == 0o002


@pytest.mark.parametrize("mask, expected", [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_atomic_write_gives_the_umask_mode_even_over_an_existing_file(tmp_path, umask, mask, expected):
    umask(mask)
    p = tmp_path / "a.bin"
    atomic_write_bytes(p, b"one")
    assert p.read_bytes() == b"one" and _mode(p) == expected
    os.chmod(p, 0o600)
    atomic_write_bytes(p, b"two")
    assert p.read_bytes() == b"two" and _mode(p) == expected


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    p = tmp_path / "a.bin"
    atomic_write_bytes(p, b"old")

    def boom(f):
        f.write(b"half")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        atomic_write(p, boom)
    assert p.read_bytes() == b"old"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.bin"]


def test_concurrent_writes_to_one_folder_do_not_collide(tmp_path):
    def job(i):
        for k in range(20):
            atomic_write_bytes(tmp_path / f"f{i}.txt", f"{i}-{k}".encode())

    threads = [threading.Thread(target=job, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(x.name for x in tmp_path.iterdir()) == [f"f{i}.txt" for i in range(4)]
    assert (tmp_path / "f3.txt").read_text() == "3-19"


@pytest.mark.parametrize("mask, expected", [(0o022, 0o644), (0o002, 0o664)])
def test_save_scene_convert_and_a_report_keep_the_umask_mode(tmp_path, umask, mask, expected):
    umask(mask)
    src = tmp_path / "scene.ply"
    save_scene(random_scene(200, degree=1), src)
    assert _mode(src) == expected
    for out in ("scene.spz", "scene.splat", "scene.compressed.ply"):
        assert main(["convert", str(src), str(tmp_path / out)]) == 0
        assert _mode(tmp_path / out) == expected, out
    # A segmentation: the object file and its JSON report.
    synth = make_scene("demo")
    save_scene(synth.scene, tmp_path / "demo.ply")
    target = synth.targets[0]
    target.prompt_camera.save(tmp_path / "cam.json")
    assert _mode(tmp_path / "cam.json") == expected
    u, v = target.click
    rc = main(["segment", str(tmp_path / "demo.ply"), "--camera", str(tmp_path / "cam.json"), "--click", f"{u},{v}",
               "--out", str(tmp_path / "obj.ply"), "--report", str(tmp_path / "report.json")])
    assert rc == 0
    assert json.loads((tmp_path / "report.json").read_text())["n_selected"] > 0
    assert _mode(tmp_path / "report.json") == expected and _mode(tmp_path / "obj.ply") == expected
