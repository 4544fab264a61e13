"""Driving the app in Debian's headless Chromium through Playwright, for the browser tests
(tests/test_app_*e2e.py) and ``sago bench app``: screenshots as arrays,
where an object is on screen, waiting for pixels to change, and the page's frames as it draws them
(its WebGL context hooked)."""

from __future__ import annotations

import io
import shutil
import time
from pathlib import Path

import numpy as np

from app.render_view import background_frame

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1280, "height": 800}
PANEL_X = 870  # viser's control panel starts about here at 1280 px: pixels right of it are not the scene
GIZMO = ((255, 32, 96), (32, 223, 128), (32, 128, 255))  # drei PivotControls' axis colours


def wait_for(predicate, timeout: float, what: str, interval: float = 0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def launch(playwright, profile: Path):
    ctx = playwright.chromium.launch_persistent_context(
        str(profile), executable_path=CHROMIUM, headless=True, args=ARGS, viewport=VIEWPORT, accept_downloads=True
    )
    ctx.set_default_timeout(30_000)
    return ctx


def shot(page) -> np.ndarray:
    """``[H, W, 3]`` uint8 screenshot of the page."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))


def close_notifications(page) -> None:
    close = page.locator("button.mantine-Notification-closeButton, .mantine-Notification-root button")
    for i in range(close.count()):
        try:
            close.nth(i).click(timeout=2000)
        except Exception:
            pass


def open_tab(app, browser, settle: float = 1.0):
    """A new page on the app, its viser client, once the panel is there and the camera settled."""
    before = set(app.server.get_clients())
    page = browser.new_page()
    page.goto(app.url)
    client = wait_for(lambda: next((c for i, c in app.server.get_clients().items() if i not in before), None), 30, "the tab to connect")
    wait_for(lambda: app.tab(client.client_id) is not None and client.camera.image_width > 0, 30, "the camera")
    wait_for(lambda: page.get_by_role("button", name="Duplicate").count() > 0, 30, "the panel")
    last = None

    def settled():
        nonlocal last
        pos = np.asarray(client.camera.position)
        ok = last is not None and np.allclose(pos, last, atol=1e-6)
        last = pos
        return ok

    wait_for(settled, 30, "the camera to settle", interval=0.5)
    time.sleep(settle)  # let the first frames render
    close_notifications(page)
    return page, client


def project(app, client, points: np.ndarray) -> np.ndarray:
    """``[N, 2]`` page pixels of world ``points`` ``[N, 3]`` with the tab's camera (the canvas fills the
    1280 x 800 page; viser may draw it at a lower resolution when frames are slow, which the camera's
    image size reports: scaled to the page); NaN behind the camera."""
    cam = app.tab(client.client_id).camera()
    uv, z = cam.project(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    uv *= VIEWPORT["width"] / cam.width
    uv[z <= 0] = np.nan
    return uv


def to_page(img: np.ndarray) -> np.ndarray:
    """An image at the camera's resolution ``[h, w, ...]`` resampled (nearest) to the page's pixels."""
    h, w = img.shape[:2]
    H, W = VIEWPORT["height"], VIEWPORT["width"]
    if (h, w) == (H, W):
        return img
    return img[(np.arange(H) * h // H)][:, (np.arange(W) * w // W)]


def silhouette(uv: np.ndarray, shape: tuple[int, int], radius: int = 4) -> np.ndarray:
    """``[H, W]`` bool: pixels within ``radius`` of any projected point ``uv`` ``[N, 2]``."""
    h, w = shape
    mask = np.zeros((h, w), bool)
    ok = np.isfinite(uv).all(axis=1)
    px = np.round(uv[ok]).astype(int)
    px = px[(px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)]
    mask[px[:, 1], px[:, 0]] = True
    return dilate(mask, radius)


def dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    out = mask.copy()
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dx * dx + dy * dy <= radius * radius:
                out |= np.roll(np.roll(mask, dy, axis=0), dx, axis=1)
    return out


def erode(mask: np.ndarray, radius: int) -> np.ndarray:
    return ~dilate(~mask, radius)


def color_distance(img: np.ndarray, color) -> np.ndarray:
    return np.linalg.norm(img.astype(np.float32) - np.asarray(color, np.float32), axis=-1)


def scene_area(shape: tuple[int, int]) -> np.ndarray:
    """``[H, W]`` bool: the part of the page left of the panel."""
    mask = np.zeros(shape, bool)
    mask[:, :PANEL_X] = True
    return mask


def until_pixels(page, predicate, timeout: float, what: str, t0: float | None = None) -> tuple[float, np.ndarray]:
    """Takes screenshots until ``predicate(img)`` holds; returns (seconds since ``t0`` (perf_counter,
    default now) to the screenshot that showed it, that screenshot). A screenshot waits for the next
    frame the page draws, so the time is an upper bound of when it was drawn."""
    t0 = time.perf_counter() if t0 is None else t0
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        img = shot(page)
        t = time.perf_counter()
        if predicate(img):
            return t - t0, img
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def server_time(tab, event: str, after: float = 0.0) -> float:
    """perf_counter of the tab's first ``event`` (see ``Tab.timings``) after ``after``."""
    return wait_for(lambda: next((t for e, t in tab.timings if e == event and t > after), None), 30, f"the server's {event!r}")


def drag(page, start: tuple[float, float], end: tuple[float, float], steps: int = 4) -> float:
    """Drags with the left button; returns the epoch time (time.time()) of the release (the
    mouse-up sent)."""
    page.mouse.move(*start)
    time.sleep(0.4)  # the gizmo under the pointer is found by a raycast in a frame
    page.mouse.down()
    for t in np.linspace(1.0 / steps, 1, steps):  # each move costs a software-rendered frame
        page.mouse.move(start[0] + t * (end[0] - start[0]), start[1] + t * (end[1] - start[1]))
    released = time.time()
    page.mouse.up()
    return released


# -- the server-rendered view ---------------------------------------------------------------------------
def check_background(app, client, img: np.ndarray, max_diff: float = 14.0) -> None:
    """The page shows the server's render of the scene at the tab's camera: not blank, in the scene's
    colours (mean absolute difference over the part left of the panel, JPEG and compositing allowed)."""
    view = app.session.view()
    ref = to_page(background_frame(view.scene, app.tab(client.client_id).camera()).rgb)
    area = scene_area(img.shape[:2])
    not_white = color_distance(img, (255, 255, 255))[area] > 40
    diff = np.abs(img.astype(float) - ref.astype(float))[area].mean()
    print(f"BACKGROUND {not_white.mean():.2f} of the view not white; mean |page - server render| {diff:.1f}")
    assert not_white.mean() > 0.03, "the background is blank"  # the guitar fills 6 % of the view
    assert diff < max_diff, f"the page differs from the server's render by {diff:.1f}"


MARK_FRONT, MARK_BEHIND = (255, 0, 255), (0, 230, 255)


def depth_markers(app, client, surface: np.ndarray):
    """Two small discs (one-point clouds) on rays through two pixels where the server's render shows ``surface`` points
    ``[N, 3]``: magenta at 0.6 of the rendered depth, cyan 8 % behind it. Returns
    ``[(handle, (u, v) page pixel, colour), ...]``."""
    cam = app.tab(client.client_id).camera()
    frame = background_frame(app.session.view().scene, cam)
    uv = project(app, client, surface)
    ok = np.isfinite(uv).all(1) & (uv[:, 0] > 40) & (uv[:, 0] < PANEL_X - 40) & (uv[:, 1] > 40) & (uv[:, 1] < 760)
    pts = uv[ok]
    med = np.median(pts, axis=0)
    out = []
    for k, (color, share) in enumerate(((MARK_FRONT, 0.6), (MARK_BEHIND, 1.08))):
        target = med + np.array([-60.0, 0.0]) if k == 0 else med + np.array([60.0, 0.0])
        s = cam.width / 1280  # page -> camera pixels
        order = np.argsort(np.linalg.norm(pts - target, axis=1))
        for i in order[:: max(1, len(order) // 600)]:  # the nearest spot inside a broad surface
            u, v = pts[i]
            r, c = int(v * s), int(u * s)
            win = frame.depth[max(r - 13, 0) : r + 14, max(c - 13, 0) : c + 14]  # what the 12 px disc covers
            z = float(frame.depth[r, c])
            if z < 100 and win.max() < 1.05 * z:  # a surface nearer than the back marker all over its disc
                break
        else:
            raise AssertionError("no broad surface to put a marker behind")
        point = cam.unproject(np.array([[u * s, v * s]]), np.array([share * z]))[0]
        radius = 12.0 * share * z / cam.fy  # 12 px on screen
        handle = client.scene.add_point_cloud(f"/test/marker{k}", np.zeros((1, 3), np.float32), color, point_size=radius,
                                              point_shape="circle", point_shading="flat", position=point)
        out.append((handle, (u, v), color))
    return out


def marker_pixels(img: np.ndarray, marker) -> int:
    _, (u, v), color = marker
    near = img[int(v) - 14 : int(v) + 15, int(u) - 14 : int(u) + 15]
    return int((color_distance(near, color) < 60).sum())


def check_depth_compositing(app, client, page, surface: np.ndarray, what: str) -> tuple[int, int]:
    """Puts the two ``depth_markers`` on ``surface`` ``[N, 3]`` and checks that the server-rendered
    background composites them by depth: the one in front shows (> 30 px of its colour), the one behind
    the surface does not (< 5 px). Returns both pixel counts; the markers are removed."""
    markers = depth_markers(app, client, surface)
    try:
        until_pixels(page, lambda im: marker_pixels(im, markers[0]) > 30, 30, "the marker in front")
        time.sleep(0.5)
        img = shot(page)
        front, behind = marker_pixels(img, markers[0]), marker_pixels(img, markers[1])
        print(f"DEPTH {what}: marker in front {front} px of its colour, marker behind the surface {behind} px")
        assert front > 30 and behind < 5
    finally:
        for m in markers:
            m[0].remove()
    return front, behind


# -- frames as the page draws them --------------------------------------------------------------------
# A screenshot makes the page draw several software-rendered frames (seconds at 40k splats), so it
# says little about when something was drawn. Instead the page's WebGL context is hooked: after every
# frame (three.js draws a whole frame in one task; the first draw call queues it), a microtask records the frame's end time
# (epoch ms, the same clock as Python's time.time()) and, while a watch is set, the mean distance to a
# colour over watched pixels read back from the drawing buffer (viser keeps it: preserveDrawingBuffer).
_FRAME_HOOK = """() => {
  if (window.__sagoFrames) return true;
  const canvases = Array.from(document.querySelectorAll('canvas')).sort((a, b) => b.width * b.height - a.width * a.height);
  let gl = null;
  for (const c of canvases) { if (c.width > 0) { gl = c.getContext('webgl2'); if (gl) break; } }
  if (!gl) return false;
  const st = window.__sagoFrames = {log: [], watch: null, pending: false, last: 0};
  const measure = (w) => {
      const W = gl.drawingBufferWidth, H = gl.drawingBufferHeight, sx = W / w.cssW, sy = H / w.cssH;
      const x0 = Math.floor(w.x0 * sx), y0 = Math.floor(w.y0 * sy), x1 = Math.ceil(w.x1 * sx), y1 = Math.ceil(w.y1 * sy);
      const bw = Math.max(1, x1 - x0), bh = Math.max(1, y1 - y0);
      const buf = new Uint8Array(bw * bh * 4);
      gl.readPixels(x0, H - y1, bw, bh, gl.RGBA, gl.UNSIGNED_BYTE, buf);
      let sum = 0;
      for (let i = 0; i < w.px.length; i += 2) {
        const x = Math.min(bw - 1, Math.max(0, Math.floor(w.px[i] * sx) - x0));
        const y = Math.min(bh - 1, Math.max(0, Math.floor(w.px[i + 1] * sy) - y0));
        const k = ((bh - 1 - y) * bw + x) * 4, a = buf[k + 3] / 255;
        const c = w.colors ? [w.colors[3 * (i >> 1)], w.colors[3 * (i >> 1) + 1], w.colors[3 * (i >> 1) + 2]] : w.color;
        // composited over the page's white background
        const r = buf[k] + (1 - a) * 255 - c[0], g = buf[k + 1] + (1 - a) * 255 - c[1], b = buf[k + 2] + (1 - a) * 255 - c[2];
        sum += Math.sqrt(r * r + g * g + b * b);
      }
      return sum / Math.max(1, w.px.length / 2);
  };
  st.measure = measure;
  const after = () => {
    st.pending = false;
    let value = null;
    if (st.watch) value = measure(st.watch); else gl.finish();
    const t = performance.timeOrigin + performance.now();
    st.last = t;
    st.log.push([t, value]);
    if (st.log.length > 2000) st.log.splice(0, 1000);
  };
  const hook = (name) => {
    const orig = gl[name].bind(gl);
    gl[name] = function (...a) { orig(...a); if (name === 'drawElementsInstanced') st.instances = a[4]; if (!st.pending) { st.pending = true; queueMicrotask(after); } };
  };
  hook('drawElementsInstanced');  // the splat mesh
  hook('drawElements');  // the server-rendered background's plane and the other nodes
  hook('drawArrays');
  return true;
}"""


# The background images as the page gets them: viser turns each image of a BackgroundImageMessage into a
# blob URL when the message is handled (logged "recv" with its size) and revokes it once three.js has
# decoded it into a texture ("decoded"); install with ``context.add_init_script(IMAGE_HOOK)``.
IMAGE_HOOK = """(() => { const log = window.__sagoImages = []; const sizes = new Map();
  const create = URL.createObjectURL.bind(URL), revoke = URL.revokeObjectURL.bind(URL);
  URL.createObjectURL = (blob) => { const u = create(blob);
    if (blob && String(blob.type).startsWith('image/')) { sizes.set(u, blob.size); log.push([performance.timeOrigin + performance.now(), 'recv', blob.size]); }
    return u; };
  URL.revokeObjectURL = (u) => { if (sizes.has(u)) { log.push([performance.timeOrigin + performance.now(), 'decoded', sizes.get(u)]); sizes.delete(u); }
    return revoke(u); };
  if (log.length > 4000) log.splice(0, 2000); })()"""


def image_log(page, since: float = 0.0) -> list[tuple[float, str, int]]:
    """``[(epoch seconds, "recv" | "decoded", bytes)]`` of the background images after ``since``
    (needs :data:`IMAGE_HOOK`)."""
    return [(t / 1000.0, e, n) for t, e, n in page.evaluate("() => window.__sagoImages || []") if t / 1000.0 > since]


def hook_frames(page) -> None:
    """Installs the frame hook (see ``_FRAME_HOOK``) once the page has its WebGL canvas."""
    wait_for(lambda: page.evaluate(_FRAME_HOOK), 30, "the WebGL canvas")


def watch_pixels(page, mask: np.ndarray, color, max_px: int = 3000) -> float:
    """From now on every drawn frame logs the mean distance to ``color`` over the pixels of ``mask``
    ``[H, W]`` (page pixels; at most ``max_px`` of them, evenly taken). ``color`` is one RGB or an image
    ``[H, W, 3]`` (each pixel compared with its own colour). The frame on screen now (the drawing buffer
    is kept) is measured at once, logged at the time it was drawn and returned; earlier frames are
    forgotten."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        raise AssertionError("nothing to watch")
    step = max(1, len(xs) // max_px)
    xs, ys = xs[::step], ys[::step]
    px = np.stack([xs, ys], 1).ravel().astype(float).tolist()
    w = {"px": px, "x0": int(xs.min()), "y0": int(ys.min()), "x1": int(xs.max()) + 1, "y1": int(ys.max()) + 1,
         "cssW": mask.shape[1], "cssH": mask.shape[0], "color": [0.0, 0.0, 0.0]}
    color = np.asarray(color, np.float64)
    if color.ndim == 3:
        w["colors"] = color[ys, xs].ravel().tolist()
    else:
        w["color"] = [float(c) for c in color]
    return page.evaluate(
        "(w) => { const st = window.__sagoFrames; st.watch = w; st.log = [[st.last, st.measure(w)]]; return st.log[0][1]; }", w
    )


def frame_log(page, since: float = 0.0) -> list[tuple[float, float | None]]:
    """``[(epoch seconds at the end of a drawn frame, watched value or None)]`` after ``since``."""
    return [(t / 1000.0, v) for t, v in page.evaluate("() => window.__sagoFrames.log") if t / 1000.0 > since]


def until_frame(page, predicate, since: float, timeout: float, what: str) -> float:
    """Seconds from ``since`` (epoch, time.time()) to the end of the first watched frame whose value
    satisfies ``predicate`` (0 if that is the frame on screen when the watch was set, drawn before
    ``since``); the watch is then cleared."""
    end = time.monotonic() + timeout
    try:
        while time.monotonic() < end:
            for t, v in frame_log(page, since - 60.0):
                if v is not None and predicate(v):
                    return max(0.0, t - since)
            time.sleep(0.1)
    finally:
        page.evaluate("() => { window.__sagoFrames.watch = null; }")
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}: values {[round(v or -1, 1) for _, v in frame_log(page, since)][-12:]}")


def frame_ms(page, since: float) -> float:
    """Median milliseconds between consecutive drawn frames after ``since`` (frames closer than 0.6 s
    apart count: a run of frames, not idle gaps)."""
    t = np.array([t for t, _ in frame_log(page, since)])
    d = np.diff(t) * 1000.0
    d = d[d < 600.0]
    return float(np.median(d)) if len(d) else float("nan")


def to_epoch(perf: float) -> float:
    """A ``time.perf_counter()`` reading as epoch seconds (the clock of :func:`frame_log`)."""
    return time.time() - (time.perf_counter() - perf)


def region_value(img: np.ndarray, mask: np.ndarray, color, max_px: int = 3000) -> float:
    """What :func:`watch_pixels` measures, on a screenshot: the mean distance to ``color`` over the
    same pixels of ``mask``."""
    ys, xs = np.nonzero(mask)
    step = max(1, len(xs) // max_px)
    return float(color_distance(img[ys[::step], xs[::step]], color).mean())


# three.js logs "computeBoundingSphere(): Computed radius is NaN" for a geometry whose positions hold NaN.
# viser's own splat mesh draws a quad with a 2-component "position" attribute, whose bounding sphere
# three.js computes with z undefined: NaN once per resize of the splat buffer (a splat node added or
# removed), harmless (a NaN sphere is never culled). This init script says which geometry each warning
# is about, so that tests can require that no node of the app's own has NaN or empty positions.
NAN_HOOK = """(() => { for (const k of ['warn', 'error']) { const o = console[k]; console[k] = function (...a) {
  if (String(a[0]).includes('computeBoundingSphere')) {
    const g = a[1], p = g && g.attributes ? g.attributes.position : null;
    const splat = !!(g && g.attributes && g.attributes.sortedIndex && p && p.itemSize === 2);
    o.call(console, 'SAGO-NAN ' + (splat ? 'viser-splat-mesh' : 'node type=' + (g ? g.type : '?') + ' n=' + (p ? p.count : -1)));
  }
  return o.apply(console, a); }; } })()"""


def nan_warnings(console: list[str]) -> tuple[int, list[str]]:
    """``(warnings about viser's splat mesh, warnings about any other geometry)`` in console texts
    logged with :data:`NAN_HOOK` installed."""
    tags = [m for m in console if m.startswith("SAGO-NAN ")]
    return sum(m == "SAGO-NAN viser-splat-mesh" for m in tags), [m for m in tags if m != "SAGO-NAN viser-splat-mesh"]


def drawn_splats(page) -> int:
    """How many splats the page's last frame drew (the splat mesh's instance count)."""
    return int(page.evaluate("() => window.__sagoFrames.instances || 0"))
