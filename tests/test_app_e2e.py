"""End-to-end: the web app in Debian's headless Chromium through Playwright, on the built-in demo scene
(16k Gaussians: software WebGL is slow). Clicks are placed by projecting an object's 3D centre with the
tab's own camera as the server sees it.

docs/screenshot.png comes from tests/test_app_real_e2e.py (SAGO_WRITE_SCREENSHOT=1: the seal, server-rendered).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

sync_api = pytest.importorskip("playwright.sync_api")

from app.server import AppOptions, SagoApp  # noqa: E402
from benchmarks.browser import ARGS, CHROMIUM, VIEWPORT, wait_for  # noqa: E402
from sago_core.scene.io import load_scene, save_scene  # noqa: E402
from sago_core.scene.synthetic import make_scene  # noqa: E402
from sago_core.session import Session  # noqa: E402

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium not installed"),
]


class SlowSteps:
    """Wraps the real planner; ``delay`` seconds after each view make the live overlays observable."""

    delay = 0.0

    def __call__(self, *args, on_step=None, **kw):
        from sago_core.plan import segment

        def step(s):
            on_step(s)
            time.sleep(self.delay)

        return segment(*args, on_step=step, **kw)


@pytest.fixture(scope="module")
def demo():
    return make_scene("demo")


@pytest.fixture(scope="module")
def slow():
    return SlowSteps()


@pytest.fixture(scope="module")
def app(demo, slow):
    session = Session(demo.scene, up=demo.up, segment_fn=slow)
    target = demo.targets[1]
    view = (target.prompt_camera.position, demo.scene.means[demo.labels == target.object_id].mean(0))
    app = SagoApp(session, AppOptions(port=0, up=demo.up, initial_view=view))
    yield app
    app.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    with sync_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium")), executable_path=CHROMIUM, headless=True, args=ARGS,
            viewport=VIEWPORT, accept_downloads=True,
        )
        ctx.set_default_timeout(30_000)
        yield ctx
        ctx.close()


def open_tab(app, browser):
    """A new page on the app and its viser client once the camera we set has arrived."""
    before = set(app.server.get_clients())
    page = browser.new_page()
    page.goto(app.url)
    client = wait_for(lambda: next((c for i, c in app.server.get_clients().items() if i not in before), None), 30, "the tab to connect")
    eye = np.asarray(app.options.initial_view[0])
    wait_for(lambda: client.camera.image_width > 0 and np.allclose(client.camera.position, eye, atol=1e-3), 30, "the initial camera")
    wait_for(lambda: page.get_by_role("button", name="Duplicate").count() > 0, 30, "the panel")
    time.sleep(1.0)  # let the first frames render
    return page, client


@pytest.fixture
def tab(app, browser, demo, slow):
    slow.delay = 0.0
    app.session.load(demo.scene, up=demo.up)
    page, client = open_tab(app, browser)
    yield page, client
    page.close()


def screen_point(app, page, client, point: np.ndarray) -> tuple[float, float]:
    cam = app.tab(client.client_id).camera()
    uv, z = cam.project(np.asarray(point, dtype=np.float64)[None])
    assert z[0] > 0 and 0 <= uv[0, 0] < cam.width and 0 <= uv[0, 1] < cam.height, "point not on screen"
    box = canvas_box(page)
    return box["x"] + uv[0, 0] * box["width"] / cam.width, box["y"] + uv[0, 1] * box["height"] / cam.height


def canvas_box(page) -> dict:
    """The 3D canvas on the page (asked once per page: each query waits for a software-rendered frame)."""
    if not hasattr(page, "_sago_canvas"):
        page._sago_canvas = page.locator("canvas").first.bounding_box()
    return page._sago_canvas


def distance_to_gizmo(cam, gizmo, points: np.ndarray) -> np.ndarray:
    """``[N]`` screen distance (px) of ``points`` ``[N, 3]`` to a transform gizmo's centre and axis arrows."""
    from sago_core.math3d import quat_to_rotmat

    centre = np.asarray(gizmo.position, dtype=np.float64)
    ends = centre + gizmo.scale * quat_to_rotmat(np.asarray(gizmo.wxyz)).T
    (c_uv,), _ = cam.project(centre[None])
    e_uv, _ = cam.project(ends)
    p_uv, _ = cam.project(points.astype(np.float64))
    dist = np.linalg.norm(p_uv - c_uv, axis=1)
    for e in e_uv:
        d = e - c_uv
        t = np.clip((p_uv - c_uv) @ d / max(d @ d, 1e-12), 0, 1)
        dist = np.minimum(dist, np.linalg.norm(p_uv - (c_uv + t[:, None] * d), axis=1))
    return dist


def object_center(demo, name: str) -> tuple[int, np.ndarray]:
    oid = next(k for k, v in demo.objects.items() if v == name)
    return oid, demo.scene.means[demo.labels == oid].mean(0)


def iou(rows: np.ndarray, truth: np.ndarray) -> float:
    inter = len(np.intersect1d(rows, truth))
    return inter / max(len(rows) + len(truth) - inter, 1)


def new_job(app, client, previous, timeout: float):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        job = app.session.client(client.client_id).job
        if job is not None and job is not previous:
            return job
        time.sleep(0.05)
    return None


def finished_job(app, client, previous=None, timeout: float = 120, click=None):
    """The tab's next job once finished. ``click()``, if given, sends the prompt; it is sent once more if
    nothing arrived (a loaded software-WebGL page can turn a slow click into a drag)."""
    attempts = 2 if click is not None else 1
    job = None
    for _ in range(attempts):
        if click is not None:
            click()
        job = new_job(app, client, previous, 20)
        if job is not None:
            break
    status = app.tab(client.client_id).gui["status"].content
    assert job is not None, f"the prompt did not reach the server (panel: {status!r})"
    assert job.wait(timeout), "segmentation did not finish"
    return job


def test_click_segment_drag_duplicate_delete_undo_export(app, tab, demo, tmp_path):
    page, client = tab
    oid, center = object_center(demo, "ball")
    page.mouse.click(*screen_point(app, page, client, center))
    job = finished_job(app, client)
    assert job.status == "done", job.error
    rows = app.session.state.object(job.object_id).rows
    # The clicked ball, not one of its neighbours: a wrong object would score near 0.
    assert iou(rows, np.flatnonzero(demo.labels == oid)) > 0.8
    for other in demo.objects:
        if other != oid:
            assert iou(rows, np.flatnonzero(demo.labels == other)) < 0.1
    assert len(job.steps) > 1 and any(s.accepted for s in job.steps if s.drone != "prompt")
    tab_state = app.tab(client.client_id)
    assert len(tab_state.overlays.frustums) >= len(job.steps) - 1  # every drone view drawn as a frustum (not the prompt view)
    wait_for(lambda: page.get_by_text("drone view(s) accepted", exact=False).count() > 0, 10, "the status line")

    # Drag the object by its gizmo's x arrow; the edit is committed on release.
    gizmo = wait_for(lambda: tab_state.nodes.gizmo, 10, "the gizmo")
    obj = app.session.state.object(job.object_id)
    start_pose = obj.pose
    axis = np.asarray(app.session.state.object(job.object_id).pose.rotation[:, 0])
    grab = np.asarray(gizmo.position) + 0.75 * gizmo.scale * axis
    x0, y0 = screen_point(app, page, client, grab)
    x1, y1 = screen_point(app, page, client, grab + 0.15 * axis)
    page.mouse.move(x0, y0)
    page.mouse.down()
    for t in np.linspace(0.25, 1, 4):  # each move costs a software-rendered frame
        page.mouse.move(x0 + t * (x1 - x0), y0 + t * (y1 - y0))
    page.mouse.up()
    moved = wait_for(lambda: app.session.state.object(job.object_id).pose is not start_pose and app.session.state.object(job.object_id), 15, "the drag to commit")
    shift = moved.pose.translation - start_pose.translation
    assert shift @ axis > 0.03 and app.session.history()[0][-1].startswith("move")

    # viser's label is not tied to its input: find the input in the label's row.
    name_box = page.locator("label", has_text="Name").locator("xpath=ancestor::div[2]").locator("input").first
    name_box.fill("red ball")
    page.get_by_role("button", name="Rename").click()
    wait_for(lambda: app.session.state.object(job.object_id).name == "red ball", 15, "rename")

    n_objects = len(app.session.state.objects)
    page.get_by_role("button", name="Duplicate").click()
    wait_for(lambda: len(app.session.state.objects) == n_objects + 1, 15, "duplicate")
    page.get_by_role("button", name="Delete").click()
    wait_for(lambda: len(app.session.state.objects) == n_objects, 15, "delete")
    page.get_by_role("button", name="Undo").click()
    wait_for(lambda: len(app.session.state.objects) == n_objects + 1, 15, "undo")

    # One click: the file is saved at once (no link in a notification to find).
    with page.expect_download(timeout=60_000) as dl:
        page.get_by_role("button", name="Download edited scene").click()
    path = tmp_path / dl.value.suggested_filename
    assert path.name == "scene.ply"
    dl.value.save_as(path)
    back = load_scene(path)
    edited = app.session.edited_scene()
    assert back.n == edited.n == demo.scene.n + len(rows)  # the duplicate adds its Gaussians
    np.testing.assert_allclose(np.sort(back.means[:, 0]), np.sort(edited.means[:, 0]), atol=1e-5)
    assert back.sh_degree == demo.scene.sh_degree


def test_box_prompt(app, tab, demo):
    page, client = tab
    oid, _ = object_center(demo, "box")
    pts = demo.scene.means[demo.labels == oid]
    cam = app.tab(client.client_id).camera()
    uv, _ = cam.project(pts.astype(np.float64))
    lo, hi = np.percentile(uv, 1, axis=0), np.percentile(uv, 99, axis=0)
    pad = 0.08 * (hi - lo)
    box = canvas_box(page)
    sx, sy = box["width"] / cam.width, box["height"] / cam.height
    (x0, y0), (x1, y1) = (lo - pad) * [sx, sy], (hi + pad) * [sx, sy]
    page.keyboard.down("Shift")
    page.mouse.move(box["x"] + x0, box["y"] + y0)
    page.mouse.down()
    for t in np.linspace(0, 1, 10):
        page.mouse.move(box["x"] + x0 + t * (x1 - x0), box["y"] + y0 + t * (y1 - y0))
        time.sleep(0.03)
    page.mouse.up()
    page.keyboard.up("Shift")
    job = finished_job(app, client)
    assert job.status == "done", job.error
    assert job.prompt.box is not None and len(job.prompt.points) == 0
    rows = app.session.state.object(job.object_id).rows
    assert iou(rows, np.flatnonzero(demo.labels == oid)) > 0.7

    # Ctrl-click adds a negative point to that prompt (same view) and replaces its result. Aim clear of
    # the selected object's gizmo, which would take the click.
    gizmo = wait_for(lambda: app.tab(client.client_id).nodes.gizmo, 10, "the gizmo")
    spot = pts[np.argmax(distance_to_gizmo(cam, gizmo, pts))]
    def ctrl_click():
        page.keyboard.down("Control")
        page.mouse.click(*screen_point(app, page, client, spot))
        page.keyboard.up("Control")

    again = finished_job(app, client, previous=job, click=ctrl_click)
    assert again.status == "done", again.error
    assert again.prompt.box is not None and again.prompt.labels.tolist() == [0]
    assert [o.id for o in app.session.state.objects] == [again.object_id]


def test_screenshot_mid_segmentation_and_cancel(app, tab, demo, slow, tmp_path):
    page, client = tab
    slow.delay = 1.0  # slow the drones down so the picture catches them in flight
    oid, center = object_center(demo, "mug")
    page.mouse.click(*screen_point(app, page, client, center))
    job = wait_for(lambda: app.session.client(client.client_id).job, 15, "the prompt")
    # The prompt view is fixed now; step back and up so the drones' orbit is in the picture.
    up = np.asarray(demo.up, dtype=np.float64)
    back = np.asarray(client.camera.position) - center
    back -= up * (back @ up)
    client.camera.position = tuple(center + 4.2 * (0.55 * back / np.linalg.norm(back) + 0.83 * up))
    client.camera.look_at = tuple(center)
    close = page.locator("button.mantine-Notification-closeButton, .mantine-Notification-root button")
    for i in range(close.count()):  # the "software WebGL" warning would cover the picture
        close.nth(i).click()
    wait_for(lambda: len(job.steps) >= 6 and not job.done.is_set(), 60, "the drones to fly")
    slow.delay = 4.0  # keep the run alive through the screenshot and the Cancel click on a loaded machine
    time.sleep(0.8)
    shot = tmp_path / "screenshot.png"
    page.screenshot(path=str(shot))
    pixels = np.frombuffer(shot.read_bytes(), np.uint8)
    assert shot.stat().st_size > 50_000 and pixels.std() > 10  # not a blank page
    tab_state = app.tab(client.client_id)
    overlays = tab_state.overlays
    assert len(overlays.frustums) >= 5 and overlays.candidates is not None and overlays.path_nodes
    assert not job.done.is_set()
    page.get_by_role("button", name="Cancel").click()
    assert job.wait(15), "cancel did not stop the run within a view"
    assert job.status == "cancelled" and app.session.state.objects == ()
    # The cancelled run still offers its prompt-view candidates: pick the second one.
    assert len(job.masks) >= 2
    slow.delay = 0.0
    chosen = overlays.mask_choices[1]  # the second mask offered (near-duplicates are left out)
    page.get_by_role("button", name="2", exact=True).click()
    again = finished_job(app, client, previous=job)
    assert again.status == "done" and again.mask_index == chosen, again.error
    np.testing.assert_array_equal(again.masks[chosen], job.masks[chosen])


def test_two_tabs_click_at_once(app, tab, browser, demo):
    page_a, client_a = tab
    page_b, client_b = open_tab(app, browser)
    try:
        ball, ball_c = object_center(demo, "ball")
        box, box_c = object_center(demo, "box")
        pa, pb = screen_point(app, page_a, client_a, ball_c), screen_point(app, page_b, client_b, box_c)
        page_a.mouse.click(*pa)
        page_b.mouse.click(*pb)
        ja, jb = finished_job(app, client_a), finished_job(app, client_b)
        assert ja.status == "done" and jb.status == "done", (ja.error, jb.error)
        ra, rb = (app.session.state.object(j.object_id).rows for j in (ja, jb))
        assert len(np.intersect1d(ra, rb)) == 0
        assert iou(ra, np.flatnonzero(demo.labels == ball)) > 0.8 and iou(rb, np.flatnonzero(demo.labels == box)) > 0.7
        assert {o.id for o in app.session.state.objects} == {ja.object_id, jb.object_id}
        # Edits are shared: each tab's object list holds both objects.
        ids = {o.id for o in app.session.state.objects}
        for c in (client_a, client_b):
            dropdown = app.tab(c.client_id).gui["objects"]
            wait_for(lambda: ids <= {int(x.split(":")[0]) for x in dropdown.options if ":" in x}, 15, "both objects listed")
    finally:
        page_b.close()


def test_upload_bad_file_keeps_scene_good_file_replaces_it(app, tab, demo, tmp_path):
    page, client = tab
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n\x00\x01")
    n, version = app.session.pool.n, app.session.state.scene_version
    upload = page.locator("input[type=file]").first
    upload.set_input_files(str(bad))
    wait_for(lambda: page.get_by_text("the current scene stays", exact=False).count() > 0, 30, "the error message")
    assert app.session.pool.n == n and app.session.state.scene_version == version
    good = tmp_path / "part.splat"
    save_scene(demo.scene.subset(np.arange(0, demo.scene.n, 4)), good)
    upload.set_input_files(str(good))
    wait_for(lambda: app.session.state.scene_version == version + 1, 60, "the upload to load")
    assert app.session.pool.n == len(range(0, demo.scene.n, 4))
    # The count this tab is shown: every Gaussian (the server-rendered view) or the splat view's share.
    n = app.session.pool.n
    counts = lambda: app.nodes.splat_counts(app.session.state)  # noqa: E731
    text = lambda: f"all {n:,} Gaussians" if app.tab(client.client_id).view.server else f"{counts()[0]:,} of {n:,}"  # noqa: E731
    wait_for(lambda: counts()[1] == n and page.get_by_text(text(), exact=False).count() > 0, 30, "the new count")
