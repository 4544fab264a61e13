"""The panel's floater clean-up (``SagoApp.clean``; ``Tab.floaters`` is a tab's preview). *Select
floaters* finds what ``sago_core.clean.find_floaters`` would remove from the background and shows it,
tinted red in the server-rendered view and as red points in both views; *Remove floaters* removes it in
one undoable edit (``Session.delete_background``). A preview belongs to the edit state it was found on:
any edit clears it."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from sago_core.errors import SagoError
from sago_core.session import EditState, SceneView

from .render_view import Frame

if TYPE_CHECKING:
    from .server import SagoApp, Tab

FLOATER_TINT = (230, 30, 30)  # red: what would go, unlike the amber of a selection
FLOATER_STRENGTH = 0.8  # the tint where a floater is what the pixel shows, fully opaque...
SEEN_ALPHA = 0.5  # ... scaled by the pixel's opacity up to this: a faint haze (alpha ~0.02 over a whole
# sky) tints as faintly as it is seen, not as a red sky
MAX_POINTS = 20_000  # red points drawn at most (a sample beyond): enough to show where they are
POINT_SPACINGS = 3.0  # each point's radius, in the scene's median spacings: a dot, not a blob


@dataclass(frozen=True, eq=False)
class FloaterPreview:
    """Floaters found for one tab.

    Attributes:
        state: the edit state they were found on (stale after any edit).
        rows: ``[M]`` int64 pool rows (background only), what *Remove floaters* removes.
        view_rows: ``[M]`` int64 their positions in that state's drawn scene (``SceneView.scene``).
        summary: one line for the panel.
    """

    state: EditState
    rows: np.ndarray
    view_rows: np.ndarray
    summary: str


@dataclass(eq=False)
class TabFloaters:
    """The floaters a tab previews: ``preview`` (None: none) and its red points' node."""

    preview: FloaterPreview | None = None
    points: Any = None


class Clean:
    """*Select floaters* / *Remove floaters* and their preview in every tab of ``app``."""

    def __init__(self, app: SagoApp) -> None:
        self.app, self.session = app, app.session

    def build(self, tab: Tab) -> None:
        """The Clean up folder's controls."""
        gui, g = tab.client.gui, tab.gui
        g["floaters"] = gui.add_button("Select floaters", icon="sparkles",
                                       hint="tint what stands apart from every surface: small clusters, faint blobs, Gaussians under the ground")  # fmt: skip
        g["floaters_info"] = gui.add_markdown("", visible=False)
        g["delete_floaters"] = gui.add_button("Remove floaters", icon="trash", color="red", disabled=True)

    def select(self, tab: Tab) -> None:
        """*Select floaters*: finds them in the scene shown and previews them in the tab."""
        from sago_core.clean import find_floaters

        g, mine = tab.gui, tab.floaters
        g["floaters_info"].content, g["floaters_info"].visible = "Looking for floaters...", True
        view = self.session.view()
        report = find_floaters(view.scene, up=self.session.up)
        view_rows = np.flatnonzero(report.mask & (view.owners == -1))
        kinds = ", ".join(f"{len(np.intersect1d(v, view_rows))} {k}" for k, v in report.kinds.items())
        summary = (f"**{len(view_rows):,}** floaters ({len(view_rows) / max(view.scene.n, 1):.2%} of the Gaussians: {kinds}), "
                   "tinted red." if len(view_rows) else "No floaters found.")
        preview = FloaterPreview(view.state, view.rows[view_rows].astype(np.int64), view_rows, summary)
        with self.app.draw_lock:
            self.clear(tab)
            self.session.select(tab.id, None)  # the tint shows one thing at a time
            mine.preview = preview if len(view_rows) else None
            if len(view_rows):
                pts = view.scene.means[view_rows]
                if len(pts) > MAX_POINTS:
                    pts = pts[np.random.default_rng(0).choice(len(pts), MAX_POINTS, replace=False)]
                mine.points = tab.client.scene.add_point_cloud(
                    "/sago/floaters", pts.astype(np.float32), FLOATER_TINT, point_size=POINT_SPACINGS * report.spacing,
                    point_shape="circle", point_shading="flat")
            self.app.nodes.sync(tab, self.session.state)
            self.app.panel.refresh(tab)
        g["floaters_info"].content, g["floaters_info"].visible = summary, True
        g["delete_floaters"].disabled = not len(view_rows)
        self.app.viewport.rerender(tab)

    def delete(self, tab: Tab) -> None:
        """*Remove floaters*: the previewed ones, in one undoable edit."""
        preview = tab.floaters.preview
        if preview is None:
            raise SagoError("select the floaters first (Clean up > Select floaters)")
        if preview.state is not self.session.state:
            raise SagoError("the scene changed since the floaters were selected: select them again")
        self.session.delete_background(preview.rows, f"delete {len(preview.rows):,} floaters")

    def sync(self, tab: Tab, state: EditState) -> None:
        """Drops a preview that ``state`` made stale (draw lock held)."""
        preview = tab.floaters.preview
        if preview is not None and preview.state is not state:
            self.clear(tab)

    def clear(self, tab: Tab) -> None:
        mine = tab.floaters
        if mine.points is not None:
            mine.points.remove()
        mine.points, mine.preview = None, None
        if tab.gui:
            tab.gui["delete_floaters"].disabled = True
            tab.gui["floaters_info"].visible = False

    def mask(self, tab: Tab, view: SceneView) -> np.ndarray | None:
        """``[N]`` bool over ``view``'s scene: the tab's previewed floaters, or None when the tab
        previews none of this state."""
        preview = tab.floaters.preview
        if preview is None or preview.state is not view.state:
            return None
        mask = np.zeros(view.scene.n, bool)
        mask[preview.view_rows] = True
        return mask


def floaters_tinted(frame: Frame, floaters: np.ndarray) -> Frame:
    """``frame`` with the pixels whose most-weighted Gaussian is one of ``floaters`` (``[N]`` bool over
    the scene it drew) blended toward red as much as they are seen (their opacity, see ``SEEN_ALPHA``)."""
    index, alpha = frame.index, frame.alpha
    hit = (index >= 0) & floaters[np.maximum(index, 0)]
    if not hit.any():
        return frame
    weight = (FLOATER_STRENGTH * np.clip(alpha[hit] / SEEN_ALPHA, 0.0, 1.0))[:, None]
    rgb = frame.rgb.copy()
    rgb[hit] = np.clip(frame.plain[hit] * (1 - weight) + np.asarray(FLOATER_TINT) * weight + 0.5, 0, 255).astype(np.uint8)
    return dataclasses.replace(frame, rgb=rgb)
