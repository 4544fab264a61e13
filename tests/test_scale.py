"""Large scenes: the arranged-captures builder (sago_core.scene.arrange) and the memory check that
refuses a scene the machine cannot hold (sago_core.memory), small and fast."""

from __future__ import annotations

import numpy as np
import pytest

from sago_core.cli.main import main
from sago_core.errors import SagoError
from sago_core.memory import available_bytes, check_memory, needed_bytes
from sago_core.scene.arrange import arrange_captures
from sago_core.scene.io import save_scene
from sago_core.scene.model import GaussianScene
from sago_core.scene.synthetic import make_scene


def _column(n: int, height: float, seed: int) -> GaussianScene:
    """A thin column standing along -y (a y-down capture), SH degree 1 with a +x-only view term."""
    rng = np.random.default_rng(seed)
    means = np.column_stack([rng.uniform(-0.1, 0.1, n), -rng.uniform(0.0, height, n), rng.uniform(-0.1, 0.1, n)])
    sh = np.zeros((n, 4, 3), np.float32)
    sh[:, 3] = 1.0  # the degree-1 coefficient of x
    return GaussianScene(means, np.tile([1.0, 0, 0, 0], (n, 1)), np.full((n, 3), -4.0), np.full(n, 2.0), sh)


def test_arranged_copies_stand_upright_apart_on_one_ground():
    captures = [_column(300, 2.0, 0), _column(200, 1.0, 1)]
    scene, copies = arrange_captures(captures, [np.array([0.0, -1.0, 0.0])] * 2, 2000)
    assert 2000 <= scene.n < 2000 + 300 and scene.n == len(copies)
    assert scene.sh.shape[1] == 4 and np.allclose(np.linalg.norm(scene.quats, axis=1), 1.0, atol=1e-5)
    boxes = []
    for k in range(copies.max() + 1):
        part = scene.means[copies == k]
        height = np.ptp(part[:, 2])
        assert height > 3 * np.ptp(part[:, 0]) and height > 3 * np.ptp(part[:, 1])  # -y became +z
        assert abs(np.percentile(part[:, 2], 0.5)) < 1e-5  # on the ground
        boxes.append((part[:, :2].min(0), part[:, :2].max(0)))
        # The view term turns with the copy (SH rotated): it points along a horizontal axis still.
        band = scene.sh[copies == k][:, 1:4]
        assert np.abs(band[:, 1]).max() < 1e-5 and np.allclose(np.linalg.norm(band, axis=1), 1.0, atol=1e-4)  # none onto z, norm kept
    for i in range(len(boxes)):
        for j in range(i):
            (lo_i, hi_i), (lo_j, hi_j) = boxes[i], boxes[j]
            assert np.any(hi_i < lo_j) or np.any(hi_j < lo_i), (i, j)


def test_a_scene_the_machine_cannot_hold_is_refused_with_the_numbers():
    need = needed_bytes(6_000_000)
    with pytest.raises(SagoError) as e:
        check_memory(6_000_000, "city.ply", available=2 * 2**30)
    text = str(e.value)
    assert "city.ply" in text and "6,000,000 Gaussians" in text and f"{need / 2**30:.1f} GB" in text and "2.0 GB" in text
    check_memory(6_000_000, "city.ply", available=need + 1)  # enough: no error


def test_available_memory_is_read_from_meminfo(tmp_path):
    f = tmp_path / "meminfo"
    f.write_text("MemTotal:       24000000 kB\nMemFree:         1000000 kB\nMemAvailable:    3000000 kB\n")
    assert available_bytes(f) == 3000000 * 1024
    assert available_bytes(tmp_path / "absent") is None


def test_sago_segment_refuses_a_scene_too_big_before_preparing_it(tmp_path, monkeypatch, capsys):
    demo = make_scene("demo")
    save_scene(demo.scene, tmp_path / "scene.ply")
    target = demo.targets[0]
    target.prompt_camera.save(tmp_path / "cam.json")
    monkeypatch.setattr("sago_core.memory.available_bytes", lambda: 1 * 2**20)
    code = main(["segment", str(tmp_path / "scene.ply"), "--camera", str(tmp_path / "cam.json"), "--click",
                 f"{target.click[0]},{target.click[1]}", "--out", str(tmp_path / "obj.ply")])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err
    assert "scene.ply" in err and "16,000 Gaussians" in err and "available" in err
    assert not (tmp_path / "obj.ply").exists()


def test_bench_scale_on_a_ground_prompts_the_object_in_the_middle_copy():
    """``sago bench scale --ground``: copies of an outdoor arrangement tiled into one ground; the prompt
    view is framed on the object of the middle copy and the click lands on it, not on the lawn."""
    from benchmarks.scale import prompt_view
    from sago_core.render import render
    from sago_core.scene.arrange import arrange_captures
    from sago_core.scene.ground import make_ground
    from sago_core.scene.model import GaussianScene

    rng = np.random.default_rng(2)
    lawn = make_ground("grass", 4.0, 20_000, rng).scene
    post = lawn.subset(np.arange(2000))
    post.means[:] = np.column_stack([rng.normal(0, 0.1, 2000), rng.uniform(-1.5, 0.0, 2000), rng.normal(0, 0.1, 2000)])
    post.sh[:] = 0.0
    scene0 = GaussianScene.concatenate([lawn, post])
    is_post = np.arange(scene0.n) >= lawn.n
    scene, copies = arrange_captures([scene0], [np.array([0.0, -1.0, 0.0])], 5 * scene0.n, gap=0.0)
    member = np.tile(is_post, int(copies.max()) + 1)[: scene.n]
    camera, (u, v), box = prompt_view(scene, copies, 1, 0, member)
    hit = render(scene, camera, want_index=True).index[int(v), int(u)]
    assert member[hit] and box[0] <= u <= box[2] and box[1] <= v <= box[3]
    # The middle copy of the 3 x 2 grid, not an edge one: its centre is nearest the grid's.
    centres = np.stack([scene.means[copies == k].mean(0) for k in range(copies.max() + 1)])
    middle = int(np.argmin(np.linalg.norm(centres[:, :2] - np.median(centres[:, :2], axis=0), axis=1)))
    assert copies[hit] == middle
