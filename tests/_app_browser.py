"""Helpers of the browser tests (tests/test_app_*e2e.py): Debian's headless Chromium through Playwright,
screenshots as arrays, where an object is on screen, and waiting for pixels to change."""

from __future__ import annotations

import io
import shutil
import time
from pathlib import Path

import numpy as np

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
    wait_for(lambda: client.client_id in app._tabs and client.camera.image_width > 0, 30, "the camera")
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
    1280 x 800 page at device scale 1); NaN behind the camera."""
    cam = app._client_camera(client)
    uv, z = cam.project(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    uv[z <= 0] = np.nan
    return uv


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
    """perf_counter of the tab's first ``event`` (see ``_Tab.timings``) after ``after``."""
    return wait_for(lambda: next((t for e, t in tab.timings if e == event and t > after), None), 30, f"the server's {event!r}")


def drag(page, start: tuple[float, float], end: tuple[float, float], steps: int = 4) -> None:
    page.mouse.move(*start)
    page.mouse.down()
    for t in np.linspace(1.0 / steps, 1, steps):  # each move costs a software-rendered frame
        page.mouse.move(start[0] + t * (end[0] - start[0]), start[1] + t * (end[1] - start[1]))
    page.mouse.up()
