"""The server-rendered view without a browser: the depth viser's background shader expects (camera z in
scene units, the far limit where nothing is drawn), the selection's tint only where it is seen, and the
render thread's progression (reduced while the camera moves, full resolution once it rests)."""

from __future__ import annotations

import time

import numpy as np

from app.render_view import FAR_DEPTH, Frame, RenderCost, ViewRenderer, background_frame, downsample, first_scale, retinted, scaled
from sago_core.cameras import look_at
from sago_core.scene.model import GaussianScene


def blob(centres, colour_sh=0.0) -> GaussianScene:
    centres = np.asarray(centres, np.float32)
    n = len(centres)
    return GaussianScene(
        means=centres,
        quats=np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
        log_scales=np.full((n, 3), np.log(0.05), np.float32),
        opacity_logits=np.full(n, 6.0, np.float32),
        sh=np.full((n, 1, 3), colour_sh, np.float32),
    )


def test_depth_is_camera_z_and_far_where_empty():
    # One opaque blob 3 units in front of the camera but off its axis: z is 3, the ray distance longer.
    camera = look_at([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0], width=64, height=64, fov_y_deg=60)
    scene = blob([[0.8, 0.0, 3.0]])
    frame = background_frame(scene, camera)
    uv, _ = camera.project(np.array([[0.8, 0.0, 3.0]]))
    z = frame.depth[int(uv[0, 1]), int(uv[0, 0])]
    assert abs(z - 3.0) < 0.05, z  # not the ray distance (3.1)
    assert frame.depth[2, 2] == FAR_DEPTH  # empty: behind everything
    assert frame.rgb.dtype == np.uint8 and frame.rgb[2, 2].tolist() == [255, 255, 255]  # the page's white


def test_tint_only_on_the_owner_pixels():
    camera = look_at([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0], width=64, height=64, fov_y_deg=60)
    scene = blob([[-0.8, 0.0, 3.0], [0.8, 0.0, 3.0]])
    owners = np.array([-1, 7])
    plain = background_frame(scene, camera)
    tinted = background_frame(scene, camera, owners=owners, tint_owner=7)
    changed = np.abs(tinted.rgb.astype(int) - plain.rgb.astype(int)).max(-1) > 10
    uv, _ = camera.project(scene.means.astype(np.float64))
    assert changed[int(uv[1, 1]), int(uv[1, 0])] and not changed[int(uv[0, 1]), int(uv[0, 0])]
    assert changed[:, 32:].sum() > 0 and changed[:, :32].sum() == 0


def test_a_retinted_frame_equals_a_rendered_one():
    # Another selection on the same pixels: the frame's index map tints it as a render would.
    camera = look_at([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0], width=64, height=64, fov_y_deg=60)
    scene = blob([[-0.8, 0.0, 3.0], [0.8, 0.0, 3.0]])
    first = background_frame(scene, camera, owners=np.array([-1, 7]), tint_owner=7)
    for owners, tint in [(np.array([-1, 7]), None), (np.array([3, 7]), 3), (np.array([3, 7]), 7)]:
        rendered = background_frame(scene, camera, owners=owners, tint_owner=tint)
        again = retinted(first, owners, tint, (255, 170, 0), 0.55)
        assert np.array_equal(again.rgb, rendered.rgb) and np.array_equal(again.depth, rendered.depth)
    assert not np.array_equal(retinted(first, np.array([3, 7]), 3, (255, 170, 0), 0.55).rgb, first.rgb)


def test_downsample_keeps_the_nearer_surface():
    depth = np.full((8, 8), 5.0, np.float32)
    depth[3, 3] = 1.0
    small = downsample(depth, 4)
    assert small.shape == (4, 4) and small[1, 1] == 1.0 and small[0, 0] == 5.0
    cam = look_at([0, 0, 0], [0, 0, 1], [0, -1, 0], width=100, height=50, fov_y_deg=50)
    half = scaled(cam, 0.5)
    assert (half.width, half.height) == (50, 25) and abs(half.fov_y - cam.fov_y) < 1e-9


class FakeScene:
    def __init__(self):
        self.sent = []

    def set_background_image(self, image, format="auto", jpeg_quality=None, depth=None):
        self.sent.append(None if image is None else image.shape[:2])


class FakeClient:
    client_id = 1

    def __init__(self):
        self.scene = FakeScene()


def test_moves_render_reduced_then_full_resolution_at_rest():
    camera = look_at([0, 0, 0], [0, 0, 1], [0, -1, 0], width=400, height=200, fov_y_deg=50)
    client = FakeClient()

    def render_fn(cam, reuse):
        time.sleep(0.02 * cam.width * cam.height / (400 * 200))  # slower at full resolution
        return Frame(np.zeros((cam.height, cam.width, 3), np.uint8), np.ones((cam.height, cam.width), np.float32))

    cams = [camera]
    view = ViewRenderer(client, render_fn, lambda: cams[-1])
    try:
        deadline = time.monotonic() + 10
        while not view.sharp and time.monotonic() < deadline:
            time.sleep(0.02)
        assert view.sharp and client.scene.sent[-1] == (200, 400)
        n = len(client.scene.sent)
        view.cost.reset(0)
        view.cost.add(400 * 200, 1.0)  # full resolution "takes" 1 s, all of it per pixel: a move renders reduced
        for k in range(5):
            cams.append(look_at([0.01 * (k + 1), 0, 0], [0, 0, 1], [0, -1, 0], width=400, height=200, fov_y_deg=50))
            view.move()
            time.sleep(0.05)
        deadline = time.monotonic() + 10
        while not view.sharp and time.monotonic() < deadline:
            time.sleep(0.02)
        later = client.scene.sent[n:]
        assert later[-1] == (200, 400), later  # full resolution once the camera rests
        assert any(s[1] < 400 for s in later[:-1]), later  # reduced while it moved
    finally:
        view.stop()
    assert client.scene.sent[-1] is None  # stopping clears the tab's background


def test_render_cost_fits_a_fixed_part_and_picks_full_resolution_when_reduced_saves_little():
    cost = RenderCost(1_000_000)
    a, b = cost.model()
    assert 0.1 < a < 0.2 and b > 0  # the prior at 1M: mostly fixed
    for px, s in [(1280 * 800, 0.6), (448 * 280, 0.45), (256 * 160, 0.42), (1280 * 800, 0.62)]:
        cost.add(px, s)
    a, b = cost.model()
    assert 0.35 < a < 0.5 and 0.1 < b * 1280 * 800 < 0.25
    camera = look_at([0, 0, 0], [0, 0, 1], [0, -1, 0], width=1280, height=800, fov_y_deg=50)
    assert first_scale(cost, camera) == 1.0  # a reduced frame would take 0.4 s of the full one's 0.6
    cost.reset(0)
    cost.add(1280 * 800, 1.0)
    cost.add(320 * 200, 1.0 / 16)  # all per pixel: reduced first
    assert first_scale(cost, camera) < 0.5


def test_a_camera_back_at_the_last_full_frame_is_not_rendered_again():
    camera = look_at([0, 0, 0], [0, 0, 1], [0, -1, 0], width=200, height=100, fov_y_deg=50)
    client = FakeClient()
    calls = []

    def render_fn(cam, reuse):
        calls.append((cam.width, cam.height))
        return Frame(np.zeros((cam.height, cam.width, 3), np.uint8), np.ones((cam.height, cam.width), np.float32))

    view = ViewRenderer(client, render_fn, lambda: camera)
    try:
        deadline = time.monotonic() + 10
        while not view.sharp and time.monotonic() < deadline:
            time.sleep(0.02)
        n_calls, n_sent = len(calls), len(client.scene.sent)
        view.move()  # the same camera (an echo)
        time.sleep(0.4)
        assert view.sharp and len(calls) == n_calls and len(client.scene.sent) == n_sent
        view.rerender()  # an edit: rendered again
        deadline = time.monotonic() + 10
        while len(calls) == n_calls and time.monotonic() < deadline:
            time.sleep(0.02)
        assert len(calls) == n_calls + 1
    finally:
        view.stop()


def test_an_edit_of_the_same_content_reuses_the_last_full_frame():
    # The app re-tints a frame whose pixels show what it would render now (same camera, same content);
    # another content, or another camera, renders.
    camera = look_at([0, 0, 0], [0, 0, 1], [0, -1, 0], width=200, height=100, fov_y_deg=50)
    cams, content, calls = [camera], ["pool"], []
    client = FakeClient()

    def render_fn(cam, reuse):
        calls.append(reuse)
        h, w = cam.height, cam.width
        return Frame(np.zeros((h, w, 3), np.uint8), np.ones((h, w), np.float32), None, np.zeros((h, w, 3), np.uint8),
                     np.full((h, w), -1, np.int32), content[0])

    view = ViewRenderer(client, render_fn, lambda: cams[-1], content_fn=lambda: content[0])

    def edit():
        n = len(calls)
        view.rerender()
        deadline = time.monotonic() + 10
        while (len(calls) == n or not view.sharp) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert len(calls) == n + 1
        return calls[-1]

    try:
        deadline = time.monotonic() + 10
        while not view.sharp and time.monotonic() < deadline:
            time.sleep(0.02)
        assert calls == [None]
        first = view.sent[-1][2]
        assert edit() is first  # a selection, a cut in place: the same pixels
        content[0] = "moved"
        assert edit() is None  # something moved: rendered
        cams.append(look_at([0.5, 0, 0], [0, 0, 1], [0, -1, 0], width=200, height=100, fov_y_deg=50))
        assert edit() is None  # another camera: rendered
    finally:
        view.stop()
