"""``sago bench app``'s account of a drag, without a browser: the background images the page decoded
while the camera moved, and the longest time it showed one."""

from __future__ import annotations

from types import SimpleNamespace

from benchmarks.app import drag_frames


def test_drag_frames_counts_the_images_decoded_during_the_drag_and_the_longest_wait():
    # Each background comes as two images (colour and depth) decoded together; images outside the
    # drag and images only received do not count.
    log = [(99.0, "decoded", 10), (100.2, "recv", 10), (100.5, "decoded", 40), (100.5, "decoded", 30),
           (101.4, "decoded", 40), (101.4, "decoded", 30), (102.5, "decoded", 40)]
    b = SimpleNamespace(image_log=lambda page, since: [r for r in log if r[0] > since])
    line = drag_frames(None, 100.0, 102.0, b)
    assert line.startswith("2 images decoded during the 2.00 s drag"), line
    assert line.endswith("the longest without a new one 0.90 s"), line  # 100.5 -> 101.4; the last wait is 0.6 s
