"""A tab's control panel (``SagoApp.panel``; ``Tab.gui`` holds its handles by name): the Scene, Segment,
Objects, Clean up, Export, Project and Help folders, their handlers (each unpacks the event and calls the
session or the part that draws what it changes), and the panel's refresh from the session."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from sago_core.errors import SagoError
from sago_core.scene.io import scene_suffixes
from sago_core.session import SceneObject

from .prompts import CLICK_LABELS
from .splats import is_software_renderer
from .view import beside_offset

if TYPE_CHECKING:
    from .server import SagoApp, Tab

STATIC = Path(__file__).resolve().parents[1] / "static"
MODE_LABELS = {"new object": "new", "add to selected": "add", "subtract from selected": "subtract"}
NONE = "(none)"


# Reports the page's WebGL renderer string through the hidden "WebGL renderer" text field (``gui["webgl"]``) (viser runs
# no script a server sends; an image's error handler in an HTML element does). The same check as viser's
# "Software WebGL rendering detected" note: a fresh canvas's UNMASKED_RENDERER_WEBGL.
_RENDERER_JS = (
    "var n=0,f=function(){var l=document.querySelector('label[for=\\'UUID\\']');"
    "if(!l){if(n++<600)setTimeout(f,100);return;}"
    "var box=l.closest('.mantine-Flex-root');if(box&&box.parentElement)box.parentElement.style.display='none';"
    "var i=box?box.querySelector('input'):null;if(!i){if(n++<600)setTimeout(f,100);return;}"
    "var r='unknown';try{var c=document.createElement('canvas');var gl=c.getContext('webgl2')||c.getContext('webgl');"
    "if(gl){var e=gl.getExtension('WEBGL_debug_renderer_info');r=e?String(gl.getParameter(e.UNMASKED_RENDERER_WEBGL)):'no debug info';}"
    "else{r='no webgl';}}catch(x){r='error';}"
    "var set=Object.getOwnPropertyDescriptor(HTMLInputElement.prototype,'value').set;set.call(i,r);"
    "i.dispatchEvent(new Event('input',{bubbles:true}));};f();"
)


def _renderer_probe(uuid: str) -> str:
    """HTML that hides the renderer field at once (CSS) and fills it in (an image's error handler)."""
    style = f'<style>div:has(> div.mantine-Flex-root label[for="{uuid}"]){{display:none!important}}</style>'
    return style + f'<img src="x:renderer" style="display:none" onerror="{_RENDERER_JS.replace("UUID", uuid)}">'


def _label(obj: SceneObject) -> str:
    return f"{obj.id}: {obj.name}"


def _id_of(label: str) -> int | None:
    return None if label == NONE else int(label.split(":", 1)[0])


class Panel:
    """The panel of every tab of ``app`` and the edit buttons' handlers."""

    def __init__(self, app: SagoApp) -> None:
        self.app, self.session = app, app.session
        self._help = (STATIC / "help.md").read_text()

    def build(self, tab: Tab) -> None:
        """The tab's panel, its handles in ``tab.gui``, and its handlers."""
        app = self.app
        gui, g, cid = tab.client.gui, tab.gui, tab.id
        with gui.add_folder("Scene"):
            g["info"] = gui.add_markdown("")
            g["upload"] = gui.add_upload_button("Open scene file", icon="upload", hint=scene_suffixes())
            g["server_view"] = gui.add_checkbox("Server-rendered view", True, hint="the server renders the scene and streams the picture "
                                                "(on by default for software WebGL and for scenes over --max-splats)")
            g["script"] = gui.add_html("")
            # The browser's WebGL renderer, filled in and hidden by the page itself (_RENDERER_JS).
            g["webgl"] = gui.add_text("WebGL renderer", "")
            g["probe"] = gui.add_html(_renderer_probe(g["webgl"]._impl.uuid))
            app.projects.build_colour_toggle(tab)
            app.projects.build_status(tab)
        with gui.add_folder("Segment"):
            if len(self.session.segmenters) > 1:
                g["segmenter"] = gui.add_dropdown("Segmenter", tuple(self.session.segmenters))
            g["click"] = gui.add_dropdown("Click on an object", CLICK_LABELS, hint="a click on the background always segments")
            g["mode"] = gui.add_dropdown("A prompt makes", tuple(MODE_LABELS))
            g["mff"] = gui.add_dropdown("MFF", ("center", "splat"), hint="Gaussian kept if its centre / its 3-sigma ellipse is in the mask")
            g["expand"] = gui.add_slider("Mask expansion (px)", 0, 10, 1, 3)
            g["status"] = gui.add_markdown("Click an object to cut it out.")
            g["cw"] = gui.add_progress_bar(0.0, color="blue")
            g["ccw"] = gui.add_progress_bar(0.0, color="orange")
            g["cancel"] = gui.add_button("Cancel", icon="x", disabled=True)
            g["views"] = gui.add_checkbox("Drone views", True, hint="show the drones' frustums and paths (they fade after a run)")
            g["masks"] = gui.add_image(np.zeros((8, 24, 3), np.uint8), label="Prompt-view masks", visible=False)
            g["pick"] = gui.add_button_group("Use mask", ("1", "2"), visible=False)
            g["mask_used"] = gui.add_markdown("", visible=False)
        with gui.add_folder("Objects"):
            g["objects"] = gui.add_dropdown("Selected", (NONE,))
            g["name"] = gui.add_text("Name", "")
            g["rename"] = gui.add_button("Rename", icon="pencil")
            g["visible"] = gui.add_checkbox("Visible", True)
            g["duplicate"] = gui.add_button("Duplicate", icon="copy")
            g["delete"] = gui.add_button("Delete", icon="trash", color="red")
            g["merge_with"] = gui.add_dropdown("Merge with", (NONE,))
            g["merge"] = gui.add_button("Merge", icon="link")
            g["undo"] = gui.add_button("Undo", icon="arrow-back-up")
            g["redo"] = gui.add_button("Redo", icon="arrow-forward-up")
            g["history"] = gui.add_markdown("")
        with gui.add_folder("Clean up", expand_by_default=False):
            app.clean.build(tab)
        with gui.add_folder("Export"):
            from sago_core.scene.io import FORMATS

            g["format"] = gui.add_dropdown("Format", tuple(FORMATS), initial_value="ply" if "ply" in FORMATS else None)
            g["download_object"] = gui.add_button("Download object", icon="download", hint="the selected object, in this format")
            g["download_scene"] = gui.add_button("Download edited scene", icon="download", hint="every visible object and the background, moves baked in")
        with gui.add_folder("Project", expand_by_default=False):
            app.projects.build(tab)
        # The gestures, folded last, so that the controls come first.
        with gui.add_folder("Help", expand_by_default=False):
            g["help"] = gui.add_markdown(self._help)

        def user(handler: Callable[[], Any]) -> Callable[[Any], None]:
            """GUI callback wrapper: ignore our own programmatic updates, report errors to the tab."""

            def run(event: Any) -> None:
                if event.client is None:
                    return
                tab.handle(handler)

            return run

        s, view, files, clean = self.session, app.viewport, app.files, app.clean
        g["webgl"].on_update(user(lambda: view.set_webgl(tab, str(g["webgl"].value))))
        g["server_view"].on_update(user(lambda: view.toggle(tab, bool(g["server_view"].value))))
        g["upload"].on_upload(user(lambda: files.upload(tab)))
        if "segmenter" in g:
            g["segmenter"].on_update(user(lambda: s.update_settings(cid, segmenter=g["segmenter"].value)))
        g["mode"].on_update(user(lambda: s.update_settings(cid, mode=MODE_LABELS[g["mode"].value])))
        g["mff"].on_update(user(lambda: s.update_settings(cid, mff=g["mff"].value)))
        g["expand"].on_update(user(lambda: s.update_settings(cid, expand=int(g["expand"].value))))
        g["cancel"].on_click(user(lambda: s.cancel(cid)))
        g["views"].on_update(user(lambda: app.overlays.show_views(tab, bool(g["views"].value))))
        g["pick"].on_click(user(lambda: app.prompts.restart(tab, mask_index=tab.overlays.mask_choices[int(g["pick"].value) - 1])))
        g["objects"].on_update(user(lambda: self.select(tab, _id_of(g["objects"].value))))
        g["rename"].on_click(user(lambda: self._on_selected(tab, lambda oid: s.rename(oid, g["name"].value))))
        g["visible"].on_update(user(lambda: self._on_selected(tab, lambda oid: s.set_visible(oid, g["visible"].value))))
        g["duplicate"].on_click(user(lambda: self._on_selected(tab, lambda oid: self._duplicate(tab, oid))))
        g["delete"].on_click(user(lambda: self._on_selected(tab, s.delete)))
        g["merge"].on_click(user(lambda: self._merge(tab)))
        g["undo"].on_click(user(lambda: self._history(tab, s.undo)))
        g["redo"].on_click(user(lambda: self._history(tab, s.redo)))
        g["download_object"].on_click(user(lambda: self._on_selected(tab, lambda oid: files.download(tab, oid))))
        g["download_scene"].on_click(user(lambda: files.download(tab, None)))
        g["floaters"].on_click(user(lambda: clean.select(tab)))
        g["delete_floaters"].on_click(user(lambda: clean.delete(tab)))

    def refresh(self, tab: Tab) -> None:
        """Object list, selection, history and counts of one tab from the session (draw lock held)."""
        g, state = tab.gui, self.session.state
        if not g:
            return
        client = self.session.client(tab.id)
        shown, total = self.app.nodes.splat_counts(state)
        if tab.view.server:
            g["info"].content = f"Server-rendered view: all {total:,} Gaussians drawn by the server" + (
                " (this browser renders WebGL in software)." if is_software_renderer(tab.view.webgl) else ".")
        else:
            decimated = f" (the least visible left out of the browser's view; segmentation and export use all {total:,})" if shown < total else ""
            g["info"].content = f"Showing **{shown:,}** of {total:,} Gaussians{decimated}."
        g["server_view"].value = tab.view.server
        labels = tuple(_label(o) for o in state.objects)
        selected = next((o for o in state.objects if o.id == client.selected), None)
        if selected is None and client.selected is not None:
            self.session.select(tab.id, None)
        g["objects"].options = (NONE,) + labels
        g["objects"].value = _label(selected) if selected else NONE
        g["merge_with"].options = (NONE,) + tuple(l for l in labels if selected is None or l != _label(selected))
        g["name"].value = selected.name if selected else ""
        g["visible"].value = selected.visible if selected else True
        g["download_object"].disabled = selected is None
        undo, redo = self.session.history()
        g["history"].content = (f"Undo: *{undo[-1]}*" if undo else "Nothing to undo.") + (f"  \nRedo: *{redo[-1]}*" if redo else "")

    def select(self, tab: Tab, object_id: int | None) -> None:
        """Selects ``object_id`` (None: nothing) in the tab: its gizmo, its tint, the panel."""
        self.session.select(tab.id, object_id)
        with self.app.draw_lock:
            if object_id is not None:  # a selection replaces the floaters' tint
                self.app.clean.clear(tab)
            self.app.nodes.sync(tab, self.session.state)
            self.refresh(tab)
        self.app.viewport.rerender(tab)  # the tint is drawn by the server
        tab.timings.append(("selected", time.perf_counter()))

    def _on_selected(self, tab: Tab, fn: Callable[[int], Any]) -> None:
        oid = self.session.client(tab.id).selected
        if oid is None:
            raise SagoError("select an object first (click it, or Objects > Selected)")
        fn(oid)

    def _duplicate(self, tab: Tab, oid: int) -> None:
        """A copy beside the original where the tab sees it whole (``view.beside_offset``)."""
        obj = self.session.state.object(oid)
        lo, hi = np.percentile(self.session.pool.subset(obj.rows).means.astype(np.float64), [2.0, 98.0], axis=0)
        corners = np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])
        offset = beside_offset(obj.pose.apply(corners), tab.camera())
        self.select(tab, self.session.duplicate(oid, offset=offset))

    def _history(self, tab: Tab, step: Callable[[], Any]) -> None:
        """Undo or redo; an object that comes back (an undone delete) is selected again."""
        before = {o.id for o in self.session.state.objects}
        step()
        back = [o.id for o in self.session.state.objects if o.id not in before]
        if back:
            self.select(tab, back[-1])

    def _merge(self, tab: Tab) -> None:
        other = _id_of(tab.gui["merge_with"].value)
        if other is None:
            raise SagoError("choose the object to merge with")
        self._on_selected(tab, lambda oid: self.select(tab, self.session.merge(oid, other)))
