"""What a tab's server-rendered view draws next: the state machine of its render thread
(``render_view.ViewRenderer``), after nerfstudio's viewer (``nerfstudio/viewer/render_state_machine.py``:
the states ``low_move``, ``low_static``, ``high`` and the actions ``move``, ``static``, ``rerender``).

A state says what the tab shows against what it should show:

- ``LOW_MOVE``: the camera moves (its last update came less than ``STATIC_S`` ago). Each update gets a
  preview frame, reduced so that it renders in about ``MOVE_FRAME_S`` (at full resolution when that is
  as cheap).
- ``LOW_STATIC``: the camera rests and the frame shown is reduced or out of date. The full-resolution
  frame follows; an edit's first frame is reduced first when full resolution would be slow.
- ``HIGH``: the camera rests and the tab shows the full-resolution frame of it and of the newest scene.
  The thread sleeps until the next action.

The actions are ``MOVE`` (a camera update), ``STATIC`` (no camera update for ``STATIC_S``, fired by the
render thread), ``RERENDER`` (what the tab draws changed) and ``SENT`` (a full-resolution frame of the
newest camera and scene was sent). Beside the state, the thread keeps the action whose frame is still
due (``MOVE``, ``RERENDER`` or None). The render loop reads the state and that action to choose the next
frame (``next_pass``). The three functions here are pure, and the tests call them directly.
"""

from __future__ import annotations

from enum import Enum

__all__ = ["RenderState", "RenderAction", "RenderPass", "TRANSITIONS", "transition", "queued", "next_pass"]


class RenderState(Enum):
    LOW_MOVE = "low_move"
    LOW_STATIC = "low_static"
    HIGH = "high"


class RenderAction(Enum):
    MOVE = "move"
    STATIC = "static"
    RERENDER = "rerender"
    SENT = "sent"


class RenderPass(Enum):
    """The frame to render next."""

    PREVIEW = "preview"  # reduced to render in about MOVE_FRAME_S, sent at most every MOVE_INTERVAL_S
    FIRST = "first"  # an edit's frame: full resolution when that is quick (FULL_FIRST_S), else reduced first
    FULL = "full"  # the tab's full resolution


_S, _A = RenderState, RenderAction
TRANSITIONS: dict[RenderState, dict[RenderAction, RenderState]] = {
    # A full frame sent while the camera moves is a preview that happened to be cheap at full
    # resolution: HIGH comes once the camera rests. The full frame is then found cached and is neither
    # rendered nor sent again.
    _S.LOW_MOVE: {_A.MOVE: _S.LOW_MOVE, _A.STATIC: _S.LOW_STATIC, _A.RERENDER: _S.LOW_MOVE, _A.SENT: _S.LOW_MOVE},
    _S.LOW_STATIC: {_A.MOVE: _S.LOW_MOVE, _A.STATIC: _S.LOW_STATIC, _A.RERENDER: _S.LOW_STATIC, _A.SENT: _S.HIGH},
    _S.HIGH: {_A.MOVE: _S.LOW_MOVE, _A.STATIC: _S.HIGH, _A.RERENDER: _S.LOW_STATIC, _A.SENT: _S.HIGH},
}


def transition(state: RenderState, action: RenderAction) -> RenderState:
    """The state after ``action`` (``TRANSITIONS``). The thread fires ``SENT`` only when nothing new
    came while the frame was rendered; otherwise the frame shown is already out of date."""
    return TRANSITIONS[state][action]


def queued(due: RenderAction | None, action: RenderAction) -> RenderAction:
    """The action whose frame is due once ``action`` (``MOVE`` or ``RERENDER``) comes on top of ``due``.
    A ``RERENDER`` stays due through later camera updates, since the next frame must still show the
    edit (nerfstudio never overwrites a rerender either)."""
    return RenderAction.RERENDER if RenderAction.RERENDER in (due, action) else action


def next_pass(state: RenderState, due: RenderAction | None) -> RenderPass | None:
    """The frame to render in ``state`` with ``due`` still to draw, or None to wait for an action. The
    thread renders ``FULL`` instead when the last full-resolution frame already shows what is due at
    this camera (an echo of the camera), or can be re-tinted to show it (``FIRST`` only)."""
    if state is RenderState.HIGH:
        return None
    if state is RenderState.LOW_MOVE:
        return None if due is None else RenderPass.PREVIEW
    return RenderPass.FIRST if due is RenderAction.RERENDER else RenderPass.FULL
