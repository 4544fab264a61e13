"""The server-rendered view's state machine (``app/render_state.py``) as pure functions: its transition
table, which frame stays due, and the frame each state renders next; then the passes a camera drag, an
edit and the first frame go through, driven as the render thread drives them."""

from __future__ import annotations

import pytest

from app.render_state import TRANSITIONS, RenderAction, RenderPass, RenderState, next_pass, queued, transition

S, A, P = RenderState, RenderAction, RenderPass


def test_every_state_has_a_transition_for_every_action():
    assert set(TRANSITIONS) == set(S)
    for state in S:
        assert set(TRANSITIONS[state]) == set(A), state


@pytest.mark.parametrize("state", list(S))
def test_a_camera_update_always_moves(state):
    assert transition(state, A.MOVE) is S.LOW_MOVE


def test_the_camera_at_rest_goes_to_low_static_then_high_once_a_full_frame_is_sent():
    assert transition(S.LOW_MOVE, A.STATIC) is S.LOW_STATIC
    assert transition(S.LOW_STATIC, A.SENT) is S.HIGH
    assert transition(S.HIGH, A.STATIC) is S.HIGH  # nothing to do at rest
    assert transition(S.LOW_STATIC, A.STATIC) is S.LOW_STATIC


def test_a_full_frame_sent_while_moving_is_a_preview():
    # The small scene's preview is at full resolution: HIGH waits until the camera rests.
    assert transition(S.LOW_MOVE, A.SENT) is S.LOW_MOVE


def test_an_edit_leaves_high_but_not_a_move():
    assert transition(S.HIGH, A.RERENDER) is S.LOW_STATIC
    assert transition(S.LOW_STATIC, A.RERENDER) is S.LOW_STATIC
    assert transition(S.LOW_MOVE, A.RERENDER) is S.LOW_MOVE


def test_an_edit_stays_due_through_camera_updates():
    assert queued(None, A.MOVE) is A.MOVE
    assert queued(None, A.RERENDER) is A.RERENDER
    assert queued(A.MOVE, A.RERENDER) is A.RERENDER
    assert queued(A.RERENDER, A.MOVE) is A.RERENDER
    assert queued(A.MOVE, A.MOVE) is A.MOVE


def test_the_next_frame_of_each_state():
    assert next_pass(S.HIGH, None) is None
    assert next_pass(S.LOW_MOVE, None) is None  # the last update's preview is shown: wait for the next or for rest
    assert next_pass(S.LOW_MOVE, A.MOVE) is P.PREVIEW
    assert next_pass(S.LOW_MOVE, A.RERENDER) is P.PREVIEW  # an edit while moving: a preview of it
    assert next_pass(S.LOW_STATIC, A.RERENDER) is P.FIRST
    assert next_pass(S.LOW_STATIC, A.MOVE) is P.FULL  # a move that the camera's rest overtook
    assert next_pass(S.LOW_STATIC, None) is P.FULL  # the full frame after the previews


class Thread:
    """The render thread's bookkeeping without a thread, a camera or a render: ``render(full)`` is a
    frame rendered and sent (at full resolution or not); ``full_first`` says whether an edit's first
    frame is at full resolution (``render_view.first_scale``)."""

    def __init__(self, full_first: bool):
        self.state, self.due, self.full_first, self.passes = S.LOW_STATIC, A.RERENDER, full_first, []

    def act(self, action: RenderAction) -> None:
        self.state, self.due = transition(self.state, action), queued(self.due, action)

    def turn(self, rested: bool) -> None:
        """One wake of the loop."""
        if rested:
            self.state = transition(self.state, A.STATIC)
        step = next_pass(self.state, self.due)
        if step is None:
            return
        full = step is P.FULL or (step is P.FIRST and self.full_first)
        self.passes.append(step.value if step is not P.FIRST else ("first full" if full else "first reduced"))
        self.due = None
        if full:
            self.state = transition(self.state, A.SENT)


def test_a_drag_renders_previews_then_one_full_frame_at_rest():
    t = Thread(full_first=True)
    t.turn(rested=True)
    assert t.passes == ["first full"] and t.state is S.HIGH  # the first frame, at full resolution when quick
    for _ in range(3):
        t.act(A.MOVE)
        t.turn(rested=False)
    t.turn(rested=False)  # no update since the last preview: nothing
    assert t.passes[1:] == ["preview"] * 3 and t.state is S.LOW_MOVE
    t.turn(rested=True)
    assert t.passes[-1] == "full" and t.state is S.HIGH
    t.turn(rested=True)
    assert len(t.passes) == 5  # HIGH: the thread sleeps


def test_a_slow_edit_renders_reduced_first_then_full():
    t = Thread(full_first=False)
    t.turn(rested=True)
    assert t.passes == ["first reduced"] and t.state is S.LOW_STATIC
    t.turn(rested=True)
    assert t.passes[-1] == "full" and t.state is S.HIGH
    t.act(A.RERENDER)
    t.turn(rested=True)
    t.turn(rested=True)
    assert t.passes[2:] == ["first reduced", "full"] and t.state is S.HIGH


def test_an_edit_during_a_drag_is_a_preview_and_the_full_frame_follows_at_rest():
    t = Thread(full_first=False)
    t.turn(rested=True)
    t.turn(rested=True)
    t.act(A.MOVE)
    t.act(A.RERENDER)
    t.turn(rested=False)
    assert t.passes[-1] == "preview"
    t.turn(rested=True)
    assert t.passes[-1] == "full" and t.state is S.HIGH  # the edit was drawn by the preview: no first pass
