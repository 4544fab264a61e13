"""``sago bench render`` runs end to end on a tiny configuration and reports what it promises."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.common import parse_count
from benchmarks.render import bench_scene
from sago_core.cli.main import main
from sago_core.errors import SagoError
from sago_core.render import render


def test_bench_render_prints_timings_memory_and_reference_speedup(capsys):
    assert main(["bench", "render", "--sizes", "3k", "--res", "64,96", "--runs", "1"]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.strip().startswith("3,000 ")]
    assert [r[1] for r in rows if r[1] != "scene"] == ["64", "96"]
    assert all(float(r[2]) > 0 for r in rows if r[1] != "scene")  # median ms
    assert all(r[7] == "1" for r in rows if r[1] != "scene")  # threads used: a 3k render runs alone
    assert "load average" in out
    assert "numpy reference" in out and "faster" in out and "max |rgb diff|" in out


def test_bench_rejects_bad_sizes(capsys):
    assert main(["bench", "render", "--sizes", "lots"]) == 2
    assert "cannot read the size 'lots'" in capsys.readouterr().err
    with pytest.raises(SagoError):
        parse_count("0.5k0")
    assert parse_count("300k") == 300_000 and parse_count("1M") == 1_000_000 and parse_count("1500") == 1500


def test_bench_scene_is_in_view_and_repeatable():
    a, cam = bench_scene(5000, seed=1)
    b, _ = bench_scene(5000, seed=1)
    np.testing.assert_array_equal(a.means, b.means)
    assert a.n == 5000 and a.sh_degree == 3
    _, z = cam.project(a.means)
    assert np.all(z > 0.5)
    out = render(a, cam.resized(64, 64))
    assert (out.alpha > 0.5).mean() > 0.5  # the surfaces fill most of the frame


def test_bench_refuses_big_torch_runs_on_cpu(capsys):
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("has a GPU")
    assert main(["bench", "render", "--backend", "torch"]) == 2
    assert "no CUDA device" in capsys.readouterr().err
