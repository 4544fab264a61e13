"""The planner with deterministic fake segmenters on the small generated "demo" scene."""

import math
import threading

import numpy as np
import pytest

from sago_core.errors import PromptError
from sago_core.plan import SegmentConfig, segment
from sago_core.plan.planner import check_value, mask_center
from sago_core.prompts import Prompt
from sago_core.render import render
from sago_core.segmenters.builtin import BuiltinSegmenter
from sago_core.segmenters.fake import FakeSegmenter, OracleSegmenter
from sago_core.segmenters.protocol import Answer3D, Segmenter3D
from sago_core.scene.synthetic import make_scene

# Small renders keep the test fast; the logic does not depend on the resolution.
CFG = SegmentConfig(prompt_size=192, drone_size=96, check_size=96)


@pytest.fixture(scope="module")
def demo():
    synth = make_scene("demo")
    return synth, synth.targets[0]  # the box


def _config(synth, **kw):
    return CFG.with_(up=tuple(float(x) for x in synth.up), **kw)


def _yaw_from_prompt(view, target) -> float:
    """Horizontal angle (degrees) between a view's position and the prompt camera's, about the target."""
    c = target.prompt_camera.position - view.camera.position
    a = view.camera.forward[:2]
    b = target.prompt_camera.forward[:2]
    return math.degrees(math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))) if np.linalg.norm(c) else 0.0


def _oracle_mask(synth, target, view):
    idx = view.index
    return (idx >= 0) & (synth.labels[np.maximum(idx, 0)] == target.object_id) & (view.alpha > 0.5)


def test_yaw_step_falls_back_from_90_to_60_to_30_when_the_check_fails(demo):
    synth, target = demo

    def mask_fn(view, points, labels, box):
        # Views more than 40 degrees from the prompt view get an empty mask: pruning everything fails.
        if view.subset is not None and _yaw_from_prompt(view, target) > 40:
            return np.zeros(view.index.shape, bool)
        return _oracle_mask(synth, target, view)

    # Occlusion-aware pruning off: an empty mask then prunes every candidate and the check must fail.
    cfg = _config(synth, drones=("cw",), occlusion_aware=False)
    res = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), cfg, segmenter=FakeSegmenter(mask_fn))
    cw = [s for s in res.steps if s.drone == "cw"]
    n = len({round(s.pitch_deg) for s in cw})  # theta_0 = 30 here, so 3 distinct pitches
    assert n == 3
    assert [round(s.yaw_deg) for s in cw[: 3 * n]] == [-90] * n + [-60] * n + [-30] * n
    assert not any(s.accepted for s in cw[: 2 * n])
    assert sum(s.accepted for s in cw[2 * n : 3 * n]) == 1
    checked = [s.check for s in cw[: 2 * n] if not math.isnan(s.check)]
    assert checked and all(c < CFG.coverage_min for c in checked)


def test_two_drones_cover_180_degrees_each_and_centre_follows_the_candidates(demo):
    synth, target = demo
    seg = OracleSegmenter(synth.labels, target.object_id)
    res = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), _config(synth), segmenter=seg)
    for name, sign in (("cw", -1), ("ccw", 1)):
        steps = [s for s in res.steps if s.drone == name]
        accepted = [s for s in steps if s.accepted]
        assert accepted, name
        assert max(sign * s.yaw_deg for s in steps) == pytest.approx(180.0)
        assert accepted[-1].coverage == pytest.approx(1.0)
        assert all(sign * s.yaw_deg > 0 for s in steps)
    gt = synth.object_indices(target.object_id)
    assert len(np.intersect1d(res.selected, gt)) / len(np.union1d(res.selected, gt)) > 0.8
    # With 60-degree steps a drone takes three; the first two orbit c_0 (from the mask's depth), the
    # third the mean of the candidates left before it.
    res = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click),
                  _config(synth, drones=("cw",), yaw_steps_deg=(60.0,)), segmenter=seg)
    steps = res.steps
    c0_views = [s for s in steps if round(s.yaw_deg) in (-60, -120)]
    looks = [s.camera.project(synth.scene.means[steps[0].candidates].mean(0)[None])[0][0] for s in c0_views]
    third = next(i for i, s in enumerate(steps) if round(s.yaw_deg) == -180)
    cam = steps[third].camera
    uv, _ = cam.project(synth.scene.means[steps[third - 1].candidates].mean(0)[None])
    assert np.allclose(uv[0], [cam.cx, cam.cy], atol=0.5)
    # ... while c_0 is not the candidates' mean, so the first views do not centre it.
    assert any(not np.allclose(p, [cam.cx, cam.cy], atol=0.5) for p in looks)


def test_initial_centre_is_the_mean_of_back_projected_mask_pixels(demo):
    synth, target = demo
    cam = target.prompt_camera.resized(96, 96)
    r = render(synth.scene, cam, want_index=True)
    mask = (r.index >= 0) & (synth.labels[np.maximum(r.index, 0)] == target.object_id) & (r.alpha > 0.5)
    c0 = mask_center(cam, r, mask)
    obj = synth.scene.means[synth.object_indices(target.object_id)]
    # The visible surface's mean lies within the object's bounds, on the camera's side of its centre.
    assert np.all(c0 > obj.min(0) - 0.01) and np.all(c0 < obj.max(0) + 0.01)
    assert np.linalg.norm(c0 - target.prompt_camera.position) < np.linalg.norm(obj.mean(0) - target.prompt_camera.position)


def test_check_value_coverage_and_miou():
    m0 = np.zeros((4, 4), bool)
    m0[:2, :2] = True
    alpha = np.zeros((4, 4), np.float32)
    alpha[:2, :] = 1.0  # covers m0 fully, plus 4 more pixels
    assert check_value(alpha, m0, "coverage", 0.3) == 1.0
    assert check_value(alpha, m0, "miou", 0.3) == pytest.approx(0.5)


def test_no_nbv_returns_the_prompt_view_mff_and_on_step_streams_every_view(demo):
    synth, target = demo
    seen = []
    seg = OracleSegmenter(synth.labels, target.object_id)
    res = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), _config(synth, planner="none"),
                  segmenter=seg, on_step=seen.append)
    assert [s.drone for s in seen] == ["prompt"] and seen[0].n_candidates == len(res.selected)
    seen.clear()
    res2 = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), _config(synth), segmenter=seg, on_step=seen.append)
    assert len(seen) == len(res2.steps) > 1
    assert set(res2.timings_ms) >= {"total", "render", "segment", "filter", "plan"}
    # The drones only prune.
    assert set(res2.selected) <= set(res.selected)


def test_cancel_stops_within_one_view(demo):
    synth, target = demo
    ev = threading.Event()
    seg = OracleSegmenter(synth.labels, target.object_id)

    def on_step(step):
        if step.drone != "prompt":
            ev.set()

    res = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), _config(synth), segmenter=seg,
                  on_step=on_step, cancel=ev)
    assert res.cancelled
    # Steps are reported per yaw step (up to one per pitch); cancelling stops before the next view.
    assert len([s for s in res.steps if s.drone != "prompt"]) <= len(CFG.pitches_deg)
    res = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), _config(synth), segmenter=seg, cancel=lambda: True)
    assert res.cancelled and [s.drone for s in res.steps] == ["prompt"]


def test_prompt_on_empty_pixels_or_outside_the_image_is_a_prompt_error(demo):
    synth, target = demo
    seg = OracleSegmenter(synth.labels, target.object_id)
    cam = target.prompt_camera
    r = render(synth.scene, cam.resized(64, 64))
    i, j = np.argwhere(r.alpha < 0.01)[0]
    with pytest.raises(PromptError, match="empty"):
        segment(synth.scene, cam, Prompt.click((j + 0.5) * cam.width / 64, (i + 0.5) * cam.height / 64), _config(synth), segmenter=seg)
    with pytest.raises(PromptError, match="outside"):
        segment(synth.scene, cam, Prompt.click(cam.width + 5, 10), _config(synth), segmenter=seg)


def test_a_picked_prompt_mask_is_used_as_m0(demo):
    from sago_core.plan import prompt_view_masks

    synth, target = demo
    cfg = _config(synth)
    masks, scores, _, regions = prompt_view_masks(synth.scene, target.prompt_camera, Prompt.click(*target.click), cfg, BuiltinSegmenter())
    assert masks.shape[1:] == (target.prompt_camera.height, target.prompt_camera.width) and len(scores) == len(masks) == len(regions)
    res = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), cfg, prompt_mask=masks[0])
    assert (res.prompt_mask == masks[0]).mean() > 0.99
    gt = synth.object_indices(target.object_id)
    assert len(np.intersect1d(res.selected, gt)) / len(np.union1d(res.selected, gt)) > 0.85


class Labels3D:
    """A ``Segmenter3D`` that answers with a labelled object's Gaussians (its visible pixels as the mask)
    and records what the planner hands it."""

    name = "labels3d"

    def __init__(self, labels, object_id):
        self.ids = np.flatnonzero(labels == object_id)
        self.calls = []

    def _answer(self, view, region):
        member = np.zeros(view.scene.n + 1, bool)
        member[region] = True
        return Answer3D(member[view.index][None], np.ones(1), [region])

    def prepare(self, scene):
        self.calls.append(("prepare", scene))
        return {"scene": scene}

    def new_correction(self):
        return []

    def segment(self, prepared, view, points=None, labels=None, box=None, correction=None):
        self.calls.append(("segment", prepared, correction))
        if correction is not None:
            correction.append(len(points))
        return self._answer(view, self.ids)

    def new_memory(self):
        return []

    def check_view(self, view, memory):
        self.calls.append(("check_view", view))
        return self._answer(view, np.intersect1d(np.concatenate(memory), view.subset))

    def remember(self, memory, view, mask, region):
        memory.append(self.ids if region is None else region)


def test_a_3d_segmenter_gets_the_callers_states_and_checks_every_drone_view(demo):
    synth, target = demo
    seg = Labels3D(synth.labels, target.object_id)
    assert isinstance(seg, Segmenter3D) and isinstance(BuiltinSegmenter(), Segmenter3D)
    assert not isinstance(OracleSegmenter(synth.labels, target.object_id), Segmenter3D)
    prepared, correction = seg.prepare(synth.scene), seg.new_correction()
    seg.calls.clear()
    steps = []
    res = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), _config(synth), segmenter=seg,
                  prepared=prepared, correction=correction, on_step=steps.append)
    assert seg.calls[0] == ("segment", prepared, correction) and correction == [1]
    drone_steps = [s for s in steps if s.drone != "prompt"]
    checked = [c for c in seg.calls if c[0] == "check_view"]
    assert len(checked) == len(drone_steps) >= 4  # the drones fly, every view checked in 3D
    assert all(c[1].subset is not None for c in checked)
    # The candidates start from the answer's region: nothing outside it is ever selected.
    assert np.isin(res.selected, seg.ids).all() and len(res.selected) > 0.8 * len(seg.ids)
    # Without a prepared state the planner prepares the scene itself, once.
    seg.calls.clear()
    segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), _config(synth, planner="none"), segmenter=seg)
    assert [c[0] for c in seg.calls] == ["prepare", "segment"] and seg.calls[0][1] is synth.scene


def test_with_a_3d_region_the_drones_circle_its_centre_from_the_first_view(demo):
    """The region is the object: its centre, not the centre of the surface the prompt view shows (nearer
    the camera by half the object's depth), is what the drones look at from their first view, so that the
    one opposite the prompt view frames the object's back and foot too."""
    synth, target = demo
    seg = Labels3D(synth.labels, target.object_id)
    res = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), _config(synth), segmenter=seg)
    centre = synth.scene.means[res.steps[0].candidates].mean(0)
    first = [s for s in res.steps if s.drone != "prompt"][:2]
    for s in first:
        uv, _ = s.camera.project(centre[None])
        assert np.allclose(uv[0], [s.camera.cx, s.camera.cy], atol=0.5)
    # The prompt view's surface centre is nearer its camera: the orbit's radius is the distance to the
    # region's centre.
    prompt_cam = target.prompt_camera
    assert np.linalg.norm(first[0].camera.position - centre) == pytest.approx(np.linalg.norm(prompt_cam.position - centre), rel=1e-3)


def test_prepared_and_correction_states_are_refused_for_a_2d_segmenter(demo):
    synth, target = demo
    with pytest.raises(ValueError, match="3D segmenter"):
        segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), _config(synth),
                segmenter=OracleSegmenter(synth.labels, target.object_id), correction=[])


def test_no_view_is_rendered_twice_for_the_same_candidates(demo):
    # Repeated renders were most of an interaction's time: the render-back check runs once per candidate
    # set, and the confirmation reuses a drone's render when the candidates did not change since.
    from sago_core.render import get_backend

    synth, target = demo

    class Recording:
        name = "recording"

        def __init__(self):
            self.calls = []

        def render(self, scene, camera, *, subset, background, want_index):
            key = (camera.world_to_camera.tobytes(), camera.width, camera.height, None if subset is None else subset.tobytes())
            self.calls.append(key)
            return get_backend("numba").render(scene, camera, subset=subset, background=background, want_index=want_index)

    rec = Recording()
    seg = BuiltinSegmenter(backend=rec)  # its drones confirm the region rather than cut it
    res = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), _config(synth), segmenter=seg, backend=rec)
    assert len(rec.calls) == len(set(rec.calls))
    assert sum(s.accepted for s in res.steps if s.drone != "prompt") >= 2  # the confirmation had views to use
    drone_views = sum(1 for s in res.steps if s.drone != "prompt")
    assert len(rec.calls) < 1 + 3 * drone_views  # fewer than a render-back and a confirmation per view



# Run in a fresh interpreter: in the test session every kernel is loaded already.
_FIRST_CLICK = r"""
import gc, json, sys
import numpy as np
from numba.core.registry import CPUDispatcher
from sago_core.cameras import Camera
from sago_core.plan import segment, warm_up
from sago_core.prompts import Prompt

def signatures():
    # issubclass of the type: isinstance on a dead weakref.proxy among the objects raises ReferenceError
    return {id(d): len(d.signatures) for d in gc.get_objects() if issubclass(type(d), CPUDispatcher)}

warm_up()
before = signatures()
if len(sys.argv) > 1:
    from sago_core.scene.io import load_scene
    target = json.load(open(sys.argv[1]))["seal"]
    scene = load_scene(sys.argv[2])
    camera, click = Camera.from_dict(target["camera"]), target["click"]
else:
    from sago_core.scene.synthetic import make_scene
    synth = make_scene("tabletop")
    scene, camera, click = synth.scene, synth.targets[0].prompt_camera, synth.targets[0].click
segment(scene, camera, Prompt.click(*click))
after = signatures()
print(sum(1 for k, n in after.items() if before.get(k, 0) != n))
"""


def test_warm_up_loads_every_kernel_a_first_click_on_a_capture_uses():
    """After ``plan.warm_up`` (the app runs it at start) a click on a real capture (the seal; a generated
    scene without the captures) compiles or loads no further kernel: the user's first click is warm."""
    import subprocess
    import sys

    from sago_core.eval.data import bench_real_dir, shared_data_dir

    targets = bench_real_dir() / "targets.json"
    seal = shared_data_dir() / "luma-seal.splat"
    args = [str(targets), str(seal)] if targets.is_file() and seal.is_file() else []
    out = subprocess.run([sys.executable, "-c", _FIRST_CLICK, *args], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "0", out.stdout  # kernels loaded after the warm-up
