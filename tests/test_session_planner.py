"""The session over the real planner and built-in segmenter on the demo scene: the selection matches
the generated labels, cancel stops within a view, and two clients segment at once."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from sago_core.prompts import Prompt
from sago_core.scene.synthetic import make_scene
from sago_core.session import JobListener, Session

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo():
    return make_scene("demo")


def target(demo, name: str):
    return next(t for t in demo.targets if t.name == name)


def iou(rows: np.ndarray, truth: np.ndarray) -> float:
    inter = len(np.intersect1d(rows, truth))
    return inter / max(len(rows) + len(truth) - inter, 1)


def test_click_and_box_cut_out_the_labelled_object(demo):
    session = Session(demo.scene, up=demo.up)
    for name, prompt_of in (("ball", lambda t: Prompt.click(*t.click)), ("box", lambda t: Prompt(box=np.array(t.box)))):
        t = target(demo, name)
        job = session.segment(1, t.prompt_camera, prompt_of(t))
        assert job.wait(120) and job.status == "done", job.error
        rows = session.state.object(job.object_id).rows
        assert iou(rows, demo.object_indices(t.object_id)) > 0.8, name
        for other in demo.objects:
            if other != t.object_id:
                assert iou(rows, demo.object_indices(other)) < 0.1
        assert job.steps[0].drone == "prompt" and {s.drone for s in job.steps[1:]} <= {"cw", "ccw"}
        assert all(s.candidates is None or len(s.candidates) == 0 or s.candidates.max() < job.view.scene.n for s in job.steps)


def test_cancel_stops_the_real_planner_within_a_view(demo):
    session = Session(demo.scene, up=demo.up)
    t = target(demo, "ball")
    drone_step = threading.Event()
    listener = JobListener(on_step=lambda job, step: drone_step.set() if step.drone != "prompt" else None)
    job = session.segment(1, t.prompt_camera, Prompt.click(*t.click), listener=listener)
    assert drone_step.wait(120)
    view_ms = max(sum(s.timings_ms.values()) for s in job.steps if s.drone != "prompt")
    start = time.perf_counter()
    session.cancel(1)
    assert job.wait(30)
    latency = time.perf_counter() - start
    assert job.status == "cancelled" and session.state.objects == ()
    # One batch of trial views (4 pitches) at most, with room for a loaded 2-core machine.
    assert latency < max(4 * 4 * view_ms / 1000.0, 2.0), f"cancel took {latency:.2f} s, one view {view_ms:.0f} ms"


def test_two_clients_segment_different_objects_at_once(demo):
    session = Session(demo.scene, up=demo.up)
    a, b = target(demo, "ball"), target(demo, "box")
    ja = session.segment(1, a.prompt_camera, Prompt.click(*a.click))
    jb = session.segment(2, b.prompt_camera, Prompt.click(*b.click))
    assert ja.wait(120) and jb.wait(120)
    assert ja.status == jb.status == "done", (ja.error, jb.error)
    ra, rb = (session.state.object(j.object_id).rows for j in (ja, jb))
    assert len(np.intersect1d(ra, rb)) == 0
    assert iou(ra, demo.object_indices(a.object_id)) > 0.8 and iou(rb, demo.object_indices(b.object_id)) > 0.8
    assert len(ra) + len(rb) + len(session.state.background) == demo.scene.n
