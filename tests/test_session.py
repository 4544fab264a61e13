"""Session logic without a browser: prompt -> segmentation -> object -> edit -> undo -> export, cancel,
and two clients at once. The planner is replaced by a fast deterministic fake (the real one is
exercised in test_session_planner.py)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from sago_core.cameras import Camera, look_at
from sago_core.errors import PromptError
from sago_core.math3d import quat_to_rotmat
from sago_core.plan.types import Segmentation, Step
from sago_core.prompts import Prompt
from sago_core.scene.model import GaussianScene
from sago_core.scene.transform import Pose
from sago_core.session import EditError, JobListener, Session, gizmo_to_pose, pose_to_gizmo

CENTERS = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])  # object 0, object 1, backdrop


def make_scene(n_per: int = 300, degree: int = 3) -> tuple[GaussianScene, np.ndarray]:
    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(3), n_per)
    spread = np.array([0.25, 0.25, 0.6])[labels, None]
    means = CENTERS[labels] + rng.normal(size=(len(labels), 3)) * spread
    scene = GaussianScene(
        means=means,
        quats=rng.normal(size=(len(labels), 4)),
        log_scales=np.full((len(labels), 3), -3.0),
        opacity_logits=np.full(len(labels), 3.0),
        sh=rng.normal(scale=0.3, size=(len(labels), (degree + 1) ** 2, 3)),
    )
    return scene, labels


CAMERA = look_at(np.array([0.0, 0.0, -6.0]), np.zeros(3), np.array([0.0, -1.0, 0.0]), width=256, height=256)


def click_on(point: np.ndarray, camera: Camera = CAMERA) -> Prompt:
    uv, _ = camera.project(np.asarray(point, dtype=np.float64)[None])
    return Prompt.click(*uv[0])


class FakePlanner:
    """Selects the ball around the first Gaussian under the click (or the box centre), in ``steps``
    views that each take ``delay`` seconds; honours ``cancel`` between views like the real planner."""

    def __init__(self, steps: int = 3, delay: float = 0.0):
        self.steps, self.delay = steps, delay
        self.calls = 0
        self.views_after_cancel = 0
        self.prompt_masks: list[np.ndarray | None] = []
        self.states: list[tuple] = []  # (scene, prepared, correction) of each call

    def segment(self, scene, camera, prompt, config, *, segmenter, prepared, correction, on_step, cancel, prompt_mask):
        self.calls += 1
        self.prompt_masks.append(prompt_mask)
        self.states.append((scene, prepared, correction))
        h, w = camera.height, camera.width
        candidates = np.ones((2, h, w), bool)
        candidates[1, :, : w // 2] = False
        if prompt_mask is not None:
            candidates = prompt_mask[None]
        uv, depth = camera.project(scene.means)
        pos = prompt.points[prompt.labels == 1]
        target = pos[0] if len(pos) else prompt.box.reshape(2, 2).mean(0)
        near = np.linalg.norm(uv - target, axis=1) < 25
        hit = np.flatnonzero(near)[np.argmin(depth[near])]
        center = scene.means[np.linalg.norm(scene.means - scene.means[hit], axis=1) < 0.8].mean(0)
        selected = np.flatnonzero(np.linalg.norm(scene.means - center, axis=1) < 0.85)
        for neg in prompt.points[prompt.labels == 0]:
            selected = selected[np.linalg.norm(uv[selected] - neg, axis=1) > 15]
        steps = [Step("prompt", 0.0, 0.0, True, 0, len(selected), 1.0, camera, mask=candidates[0],
                      thumbnail=np.zeros((h, w, 3), np.uint8), candidates=selected)]
        on_step(steps[0])
        for i in range(self.steps):
            if cancel.is_set():
                return Segmentation(selected, scene.n, candidates[0], candidates, steps, {}, cancelled=True)
            time.sleep(self.delay)
            step = Step("cw" if i % 2 else "ccw", 30.0 * i, 0.0, True, 0, len(selected), 1.0, camera,
                        coverage=(i + 1) / self.steps, candidates=selected)
            steps.append(step)
            on_step(step)
            if cancel.is_set():
                self.views_after_cancel += 1
        return Segmentation(selected, scene.n, candidates[0], candidates, steps, {}, cancelled=False)


def make_session(planner: FakePlanner | None = None, **kw) -> tuple[Session, np.ndarray, FakePlanner]:
    scene, labels = make_scene(**kw)
    planner = planner or FakePlanner()
    session = Session(scene, segment_fn=planner.segment, config_fn=lambda s, up: s)
    return session, labels, planner


def run(session: Session, client: int, prompt: Prompt, **kw):
    job = session.segment(client, CAMERA, prompt, **kw)
    assert job.wait(10), "segmentation did not finish"
    return job


def test_click_makes_an_object_of_the_clicked_gaussians():
    session, labels, planner = make_session()
    steps = []
    job = run(session, 1, click_on(CENTERS[0]), listener=JobListener(on_step=lambda j, s: steps.append(len(s.candidates))))
    assert job.status == "done", job.error
    obj = session.state.object(job.object_id)
    assert obj.name == f"object {job.object_id}"
    got = labels[obj.rows]
    assert (got == 0).mean() > 0.95 and len(obj.rows) > 0.8 * (labels == 0).sum()
    assert len(np.intersect1d(obj.rows, session.state.background)) == 0
    assert len(obj.rows) + len(session.state.background) == session.pool.n
    assert len(steps) == 4 and job.masks.shape == (2, 256, 256) and job.mask_index == 0
    assert job.prompt_rgb.shape == (256, 256, 3)
    assert planner.prompt_masks == [None]  # no pick: the planner takes its own best mask
    assert session.history()[0] == [f"segment object {job.object_id}"]


def test_edits_and_undo_redo_restore_every_state():
    session, labels, _ = make_session()
    a = run(session, 1, click_on(CENTERS[0])).object_id
    b = run(session, 1, click_on(CENTERS[1])).object_id
    states = [session.state]
    session.rename(a, "left ball"); states.append(session.state)
    session.move_pivot_to(a, np.array([1.0, 0, 0, 0]), np.array([0.0, 3.0, 0.0])); states.append(session.state)
    c = session.duplicate(a); states.append(session.state)
    session.set_visible(b, False); states.append(session.state)
    m = session.merge(a, b); states.append(session.state)
    session.delete(c); states.append(session.state)

    obj = session.state.object(m)
    assert obj.name == "left ball + object 2" and {o.id for o in session.state.objects} == {m}
    assert len(obj.rows) >= (labels < 2).sum() * 0.8
    # Merged geometry keeps the first object where it was moved.
    merged = session.object_scene(m)
    moved_part = merged.means[merged.means[:, 1] > 1.5]
    assert len(moved_part) > 0.8 * (labels == 0).sum()
    for expected in reversed(states[:-1]):
        session.undo()
        assert session.state is expected
    for expected in states[1:]:
        session.redo()
        assert session.state is expected
    with pytest.raises(EditError, match="nothing to redo"):
        session.redo()


def test_new_edit_clears_redo_and_bad_edits_are_clear_errors():
    session, _, _ = make_session()
    a = run(session, 1, click_on(CENTERS[0])).object_id
    session.rename(a, "x")
    session.undo()
    session.set_visible(a, False)
    assert session.history()[1] == []
    with pytest.raises(EditError, match="no object with id 99"):
        session.delete(99)
    with pytest.raises(EditError, match="1 to 80 characters"):
        session.rename(a, "   ")
    with pytest.raises(EditError, match="two different"):
        session.merge(a, a)
    with pytest.raises(PromptError, match="outside"):
        session.segment(1, CAMERA, Prompt.click(900, 10))
    with pytest.raises(EditError, match="needs a selected object"):
        session.update_settings(1, mode="add")
        session.segment(1, CAMERA, click_on(CENTERS[1]))
    with pytest.raises(EditError, match="unknown segmenter"):
        session.update_settings(1, segmenter="sam9")


def test_refine_add_and_subtract_with_a_moved_target():
    session, labels, _ = make_session()
    a = run(session, 1, click_on(CENTERS[0])).object_id
    # Move the object out of the way, then add the other ball to it and take it back out.
    session.move_pivot_to(a, np.array([1.0, 0, 0, 0]), np.array([-1.0, 3.0, 0.0]))
    session.select(1, a)
    session.update_settings(1, mode="add")
    job = run(session, 1, click_on(CENTERS[1]))
    assert job.status == "done", job.error
    obj = session.state.object(a)
    world = session.object_scene(a).means
    # The added ball stays where it was seen (its rows were re-expressed in the object's frame).
    assert np.sum(np.linalg.norm(world - CENTERS[1], axis=1) < 0.9) > 0.8 * (labels == 1).sum()
    assert np.all(labels[session.state.background] != 1) or np.mean(labels[session.state.background] == 1) < 0.05
    session.update_settings(1, mode="subtract")
    job = run(session, 1, click_on(CENTERS[1]))
    assert job.status == "done", job.error
    after = session.object_scene(a).means
    assert np.sum(np.linalg.norm(after - CENTERS[1], axis=1) < 0.9) == 0
    back = session.pool.means[session.state.background]
    assert np.sum(np.linalg.norm(back - CENTERS[1], axis=1) < 0.9) > 0.8 * (labels == 1).sum()
    assert len(session.state.object(a).rows) < len(obj.rows)


def test_cancel_stops_within_one_view_and_commits_nothing():
    planner = FakePlanner(steps=20, delay=0.05)
    session, _, _ = make_session(planner)
    before = session.state
    first_step = threading.Event()
    job = session.segment(1, CAMERA, click_on(CENTERS[0]), listener=JobListener(on_step=lambda j, s: first_step.set()))
    assert first_step.wait(5)
    session.cancel(1)
    assert job.wait(5)
    assert job.status == "cancelled" and job.object_id is None
    assert planner.views_after_cancel <= 1 and len(job.steps) < 21
    assert job.masks is not None  # the candidates still come back for the panel
    assert session.state is before and session.history() == ([], [])


def test_new_prompt_cancels_the_running_one_of_the_same_client_only():
    planner = FakePlanner(steps=8, delay=0.05)
    session, labels, _ = make_session(planner)
    slow_other = session.segment(2, CAMERA, click_on(CENTERS[1]))
    first = session.segment(1, CAMERA, click_on(CENTERS[0]))
    time.sleep(0.1)
    second = session.segment(1, CAMERA, click_on(CENTERS[2] + [0, 0, -0.5]))
    for job in (first, second, slow_other):
        assert job.wait(10)
    assert first.status == "cancelled"
    assert second.status == "done" and slow_other.status == "done"
    assert {o.id for o in session.state.objects} == {second.object_id, slow_other.object_id}
    assert np.mean(labels[session.state.object(slow_other.object_id).rows] == 1) > 0.95


def test_two_clients_segmenting_and_editing_concurrently_keep_one_consistent_scene():
    planner = FakePlanner(steps=4, delay=0.02)
    session, labels, _ = make_session(planner)
    seen = []
    session.subscribe(lambda state: seen.append(state))
    jobs = {}

    def client(cid: int, center: np.ndarray) -> None:
        jobs[cid] = run(session, cid, click_on(center))
        for i in range(20):
            session.rename(jobs[cid].object_id, f"c{cid} #{i}")
            session.move(jobs[cid].object_id, Pose(translation=[0, 0.01 * i, 0]))

    threads = [threading.Thread(target=client, args=(cid, CENTERS[cid - 1])) for cid in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(20)
        assert not t.is_alive()
    state = session.state
    a, b = (state.object(jobs[c].object_id) for c in (1, 2))
    assert a.name == "c1 #19" and b.name == "c2 #19"
    assert len(np.intersect1d(a.rows, b.rows)) == 0
    assert len(a.rows) + len(b.rows) + len(state.background) == session.pool.n
    assert np.mean(labels[a.rows] == 0) > 0.95 and np.mean(labels[b.rows] == 1) > 0.95
    undo, _ = session.history()
    assert len(undo) == 2 + 2 * 40 and len(seen) == len(undo)
    for _ in undo:
        session.undo()
    assert session.state.objects == () and len(session.state.background) == session.pool.n


def test_segmentation_skips_gaussians_another_client_moved_meanwhile():
    planner = FakePlanner(steps=5, delay=0.05)
    session, labels, _ = make_session(planner)
    a = run(session, 1, click_on(CENTERS[0])).object_id
    job = session.segment(2, CAMERA, click_on(CENTERS[0]))  # client 2 cuts the same ball...
    time.sleep(0.05)
    session.move(a, Pose(translation=[0, 5, 0]))  # ...while client 1 drags it away
    assert job.wait(10)
    assert job.status == "failed" and "nothing that is still in the scene" in job.error
    assert len(session.state.object(a).rows) > 0


def test_gizmo_pose_round_trip():
    pivot = np.array([0.5, -1.0, 2.0])
    q = np.array([0.9, 0.1, -0.3, 0.2])
    pose = gizmo_to_pose(q, np.array([3.0, 0.0, 1.0]), pivot, scale=2.0)
    np.testing.assert_allclose(pose.apply(pivot[None])[0], [3.0, 0.0, 1.0], atol=1e-12)
    wxyz, pos = pose_to_gizmo(pose, pivot)
    np.testing.assert_allclose(quat_to_rotmat(wxyz), quat_to_rotmat(q), atol=1e-12)
    np.testing.assert_allclose(pos, [3.0, 0.0, 1.0], atol=1e-12)


def test_picking_another_prompt_mask_reruns_with_it():
    session, _, planner = make_session()
    first = run(session, 1, click_on(CENTERS[0]))
    job = session.resegment(1, mask_index=1)
    assert job.wait(10) and job.status == "done", job.error
    assert job.mask_index == 1 and np.array_equal(planner.prompt_masks[-1], job.masks[1]) and not job.masks[1].all()
    assert len(session.state.objects) == 1 and session.history()[0] == [f"segment object {job.object_id}"]
    assert first.status == "done"
    with pytest.raises(EditError, match="mask 5 does not exist"):
        session.resegment(1, mask_index=4)


def test_resegment_with_a_negative_click_replaces_the_last_result():
    session, labels, _ = make_session()
    first = run(session, 1, click_on(CENTERS[0]))
    uv, _ = CAMERA.project(CENTERS[0][None] + [[0.0, -0.2, 0.0]])
    job = session.resegment(1, extra_point=(uv[0, 0], uv[0, 1], 0))
    assert job.wait(10) and job.status == "done", job.error
    ids = [o.id for o in session.state.objects]
    assert ids == [job.object_id]  # the first result was undone, not kept beside the new one
    assert len(session.state.object(job.object_id).rows) < len(first.result.selected)
    assert job.prompt.labels.tolist() == [1, 0]
    assert session.history()[0] == [f"segment object {job.object_id}"]


def test_the_session_prepares_each_scene_once_and_holds_one_correction_state_per_client():
    from sago_core.segmenters.builtin import BuiltinCorrection
    from sago_core.segmenters.graph3d import SceneGraph

    session, _, planner = make_session()
    first = run(session, 1, click_on(CENTERS[0]))
    uv, _ = CAMERA.project(CENTERS[0][None] + [[0.0, -0.2, 0.0]])
    assert session.resegment(1, extra_point=(uv[0, 0], uv[0, 1], 0)).wait(10)
    run(session, 2, click_on(CENTERS[1]))
    (scene_a, graph_a, corr_a), (scene_b, graph_b, corr_b), (scene_c, graph_c, corr_c) = planner.states
    assert isinstance(graph_a, SceneGraph) and scene_a is scene_b is scene_c and graph_a is graph_b is graph_c
    assert isinstance(corr_a, BuiltinCorrection) and corr_a is corr_b and corr_c is not corr_a
    # A moved object makes a new scene object: its own graph. The client's correction state stays.
    session.move_pivot_to(first.object_id, np.array([1.0, 0, 0, 0]), np.array([-1.0, 3.0, 0.0]))
    run(session, 1, click_on(CENTERS[1]))
    scene_d, graph_d, corr_d = planner.states[-1]
    assert scene_d is not scene_a and graph_d is not graph_a and len(graph_d.local) == scene_d.n and corr_d is corr_a
    # A new scene: new graphs, and corrections of the old scene's prompts are dropped.
    session.load(make_scene(n_per=50)[0])
    run(session, 1, click_on(CENTERS[0]))
    _, graph_e, corr_e = planner.states[-1]
    assert graph_e is not graph_a and corr_e is not corr_a


def test_export_bakes_transforms_and_round_trips(tmp_path):
    io = pytest.importorskip("sago_core.scene.io")
    session, labels, _ = make_session()
    a = run(session, 1, click_on(CENTERS[0])).object_id
    q = np.array([np.cos(0.5), 0.0, np.sin(0.5), 0.0])
    session.move_pivot_to(a, q, np.array([0.0, 2.0, 0.0]))
    session.duplicate(a)
    path = session.export(tmp_path / "edited.ply")
    back = io.load_scene(path)
    assert back.n == session.edited_scene().n == session.pool.n + len(session.state.object(a).rows)
    assert back.sh_degree == 3
    np.testing.assert_allclose(np.sort(back.means[:, 1]), np.sort(session.edited_scene().means[:, 1]), atol=1e-5)
    obj_bytes = session.export_bytes("obj.ply", object_id=a)
    (tmp_path / "obj.ply").write_bytes(obj_bytes)
    obj = io.load_scene(tmp_path / "obj.ply")
    assert obj.n == len(session.state.object(a).rows)
    np.testing.assert_allclose(np.median(obj.means, 0), [0.0, 2.0, 0.0], atol=0.05)
    with pytest.raises(Exception, match="extension"):
        session.export(tmp_path / "edited.xyz")
    assert not (tmp_path / "edited.xyz").exists()


def test_exported_rotated_sh3_object_renders_like_the_rotated_original(tmp_path):
    io = pytest.importorskip("sago_core.scene.io")
    render = pytest.importorskip("sago_core.render").render
    session, _, _ = make_session()
    a = run(session, 1, click_on(CENTERS[0])).object_id
    original = session.object_scene(a)
    angle = 1.1
    q = np.array([np.cos(angle / 2), np.sin(angle / 2) / np.sqrt(2), 0.0, np.sin(angle / 2) / np.sqrt(2)])
    session.move_pivot_to(a, q, np.array([0.0, 0.0, 0.0]))
    session.export(tmp_path / "obj.ply", object_id=a)
    exported = io.load_scene(tmp_path / "obj.ply")
    pose = session.state.object(a).pose
    # A camera moved with the object sees the exported object as CAMERA saw the original.
    inv = np.eye(4)
    inv[:3, :3] = pose.rotation.T
    inv[:3, 3] = -pose.rotation.T @ pose.translation
    moved_cam = Camera(CAMERA.width, CAMERA.height, CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy, CAMERA.world_to_camera @ inv)
    ref = render(original, CAMERA).rgb
    got = render(exported, moved_cam).rgb
    assert np.abs(got - ref).max() < 0.02
    # Without SH rotation the same comparison fails: the test can tell.
    unrotated = GaussianScene(exported.means, exported.quats, exported.log_scales, exported.opacity_logits, original.sh)
    assert np.abs(render(unrotated, moved_cam).rgb - ref).max() > 0.05


def test_load_replaces_scene_and_cancels_jobs():
    planner = FakePlanner(steps=20, delay=0.05)
    session, _, _ = make_session(planner)
    job = session.segment(1, CAMERA, click_on(CENTERS[0]))
    new_scene, _ = make_scene(n_per=50)
    session.load(new_scene)
    assert job.wait(5) and job.status == "cancelled"
    assert session.state.scene_version == 1 and session.pool.n == 150 and session.history() == ([], [])


def test_view_maps_every_drawn_gaussian_to_its_row_and_owner():
    from sago_core.session import compose_view

    session, labels, _ = make_session()
    a = run(session, 1, click_on(CENTERS[0])).object_id
    fast = session.view()
    assert fast.scene is session.pool  # cut but unmoved: no copy
    assert np.all(fast.owners[session.state.object(a).rows] == a) and np.all(fast.owners[session.state.background] == -1)
    session.move(a, Pose(translation=[0.0, 1.0, 0.0]))
    moved = session.view()
    assert moved.scene is not session.pool and moved.scene.n == session.pool.n
    part = moved.owners == a
    np.testing.assert_allclose(moved.scene.means[part], session.pool.means[moved.rows[part]] + [0, 1, 0], atol=1e-6)
    np.testing.assert_array_equal(moved.scene.means[~part], session.pool.means[moved.rows[~part]])
    session.undo()
    # Clicking the cut (unmoved) object again moves its Gaussians into the new object.
    b = run(session, 1, click_on(CENTERS[0])).object_id
    assert [o.id for o in session.state.objects] == [b] and np.mean(labels[session.state.object(b).rows] == 0) > 0.95
    session.duplicate(b)
    dup = compose_view(session.state, session.pool)
    assert dup.scene.n == session.pool.n + len(session.state.object(b).rows)


def test_pick_reads_the_drawn_maps_as_a_render_of_its_window_would():
    """A click on a frame the caller already rendered (the app's server-rendered view) reads the window
    from its maps: the same object and surface point as the window's own render; maps of another scene,
    or a window over the image's edge, are not read (rendered instead)."""
    from sago_core.render import render
    from sago_core.session import DrawnMaps

    session, labels, _ = make_session()
    job = run(session, 1, click_on(CENTERS[0]))
    view = session.view()
    out = render(view.scene, CAMERA, want_index=True)
    drawn = DrawnMaps(view.scene, out.index, out.alpha, out.depth)
    probes = [CENTERS[0], CENTERS[1], CENTERS[2], CENTERS[0] + [0.3, 0.2, 0.0]]
    # The last pixel's window crosses the image's top edge: rendered, whatever the maps.
    pixels = [CAMERA.project(np.asarray(p, float)[None])[0][0] for p in probes] + [np.array([200.0, 1.0])]
    picked = []
    for u, v in pixels:
        a, b = session.pick(CAMERA, u, v), session.pick(CAMERA, u, v, drawn=drawn)
        assert a.object_id == b.object_id and abs(a.alpha - b.alpha) < 1e-4
        assert (a.point is None) == (b.point is None) and (a.point is None or np.allclose(a.point, b.point, atol=1e-3))
        picked.append(b.object_id)
    assert picked[0] == job.object_id and picked[1] is None  # the object, and the other ball (background)
    # Maps that say "nothing here" everywhere: read only while their scene is the one drawn.
    empty = DrawnMaps(view.scene, np.full_like(out.index, -1), np.zeros_like(out.alpha), np.zeros_like(out.depth))
    u, v = pixels[0]
    assert session.pick(CAMERA, u, v, drawn=empty).object_id is None
    stale = DrawnMaps(view.scene.subset(np.arange(10)), empty.index, empty.alpha, empty.depth)
    assert session.pick(CAMERA, u, v, drawn=stale).object_id == job.object_id
    with pytest.raises(Exception, match="drawn.index"):
        session.pick(CAMERA, u, v, drawn=DrawnMaps(view.scene, out.index[:-1], out.alpha, out.depth))
