"""Helpers of the browser tests (tests/test_app_*e2e.py); they live in app/browser.py, which
``sago bench app`` uses too."""

from app.browser import (  # noqa: F401
    CHROMIUM, ARGS, VIEWPORT, PANEL_X, GIZMO, NAN_HOOK, wait_for, launch, shot, close_notifications,
    open_tab, project, silhouette, to_page, dilate, erode, color_distance, scene_area, until_pixels,
    server_time, drag, hook_frames, watch_pixels, frame_log, until_frame, frame_ms, to_epoch,
    region_value, nan_warnings, drawn_splats, check_background, check_depth_compositing, depth_markers, marker_pixels,
    MARK_FRONT, MARK_BEHIND,
)
