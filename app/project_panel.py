"""The panel's Project folder and the *Colour by object* view (``SagoApp.projects``).

The session is saved into its project (``sago_core.project``) after every edit by an ``AutoSave``
thread; the folder shows the project's name, where it is and the last save's time. *New project* starts
an empty project on the scene shown (the current one keeps what it holds), *Open project* opens one
(with its scene, when that is another file), *Save as* copies the session, history included, into a
new project and goes on saving there. Paths are on the server's disk: relative ones are taken from the
current project's folder (or the scene's, or the working directory).
"""

from __future__ import annotations

import colorsys
import threading
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sago_core import project as pj
from sago_core.errors import SagoError
from sago_core.session import History

from .view import view_direction

if TYPE_CHECKING:
    from .render_view import Frame
    from .server import SagoApp, Tab

HUE_STRENGTH = 0.7  # an object's own colours still show through its hue
GOLDEN = 0.6180339887498949  # hues of consecutive ids a golden ratio of the circle apart: never close


def object_hue(object_id: int) -> tuple[int, int, int]:
    """The colour (0-255) object ``object_id`` gets in the *Colour by object* view."""
    r, g, b = colorsys.hsv_to_rgb((object_id * GOLDEN) % 1.0, 0.85, 0.95)
    return int(r * 255 + 0.5), int(g * 255 + 0.5), int(b * 255 + 0.5)


def hued(rgb: np.ndarray, index: np.ndarray, owners: np.ndarray, skip: int | None = None) -> np.ndarray:
    """``[H, W, 3]`` uint8: ``rgb`` with every pixel whose most-weighted Gaussian (``index`` ``[H, W]``)
    belongs to an object (``owners`` ``[N]`` > 0) blended toward that object's hue; ``skip`` (the
    selection, tinted already) is left as it is."""
    own = np.where(index >= 0, owners[np.maximum(index, 0)], -1)
    ids = [int(i) for i in np.unique(own) if i > 0 and i != skip]
    if not ids:
        return rgb
    out = rgb.copy()
    for oid in ids:
        hit = own == oid
        out[hit] = np.clip((1.0 - HUE_STRENGTH) * rgb[hit] + HUE_STRENGTH * np.asarray(object_hue(oid), np.float32) + 0.5, 0, 255).astype(np.uint8)
    return out


def _local_time(iso: str) -> str:
    return datetime.fromisoformat(iso.replace("Z", "+00:00")).astimezone().strftime("%H:%M:%S")


class ProjectPanel:
    """The Project folder of every tab, the autosave behind it, and the *Colour by object* toggle, for
    ``app`` (a ``SagoApp``). Saves the session into ``writer``'s project (None: not saved until *Save
    as*); ``scene_path`` is the file the session's scene was read from (None: the demo)."""

    def __init__(self, app: SagoApp, writer: pj.ProjectWriter | None, scene_path: Path | None) -> None:
        self.app, self.session = app, app.session
        self._project_lock = threading.Lock()
        self._scene_file = (self.session.state.scene_version, scene_path)  # valid while that scene is shown
        self._project_note = "No project: *Project > Save as* keeps this session." if writer is None else ""
        self.autosave = pj.AutoSave(self.session, on_save=self._project_saved)
        if writer is not None:
            self.autosave.attach(writer)

    def stop(self) -> None:
        self.autosave.stop()

    # -- the panel -----------------------------------------------------------------------------------------
    def build_colour_toggle(self, tab: Tab) -> None:
        g = tab.gui
        g["colour"] = tab.client.gui.add_checkbox("Colour by object", False, hint="each object in its own hue")
        g["colour"].on_update(lambda e: e.client is not None and tab.handle(lambda: self._set_colour(tab, bool(g["colour"].value))))

    def build_status(self, tab: Tab) -> None:
        """The project's name and last save, or why it is not saved (in the Scene folder, in sight)."""
        tab.gui["project_info"] = tab.client.gui.add_markdown(self.project_line())

    def build(self, tab: Tab) -> None:
        """The Project folder: where, and *New project*, *Open project*, *Save as*."""
        gui, g = tab.client.gui, tab.gui
        g["project_path"] = gui.add_text("Project folder", self._suggested_path(), hint="a folder on the server (NAME.sago)")
        g["project_new"] = gui.add_button("New project", icon="file-plus", hint="an empty project on this scene, at the folder above "
                                          "(the current project keeps its objects)")
        g["project_open"] = gui.add_button("Open project", icon="folder-open", hint="the project at the folder above, with its scene")
        g["project_save_as"] = gui.add_button("Save as", icon="device-floppy", hint="this session, history included, into a new "
                                              "project at the folder above; saving goes on there")
        for key, fn in (("project_new", self.new_project), ("project_open", self.open_project), ("project_save_as", self.save_project_as)):
            g[key].on_click(lambda e, fn=fn: e.client is not None and tab.handle(lambda: fn(tab)))

    def project_line(self) -> str:
        """The panel's line: the project's name and last save, or why the session is not saved."""
        writer = self.autosave.writer
        if writer is None:
            return self._project_note
        saved = f"saved {_local_time(writer.saved)}" if writer.saved else "not saved yet"
        return f"Project **{writer.name}**, {saved}" + (f"  \n{self._project_note}" if self._project_note else "")

    def _show_project(self) -> None:
        line = self.project_line()
        for tab in self.app.tabs():
            if "project_info" in tab.gui:
                tab.gui["project_info"].content = line

    def _project_saved(self, saved: str | None, error: str | None) -> None:
        """The autosave's report (its thread): the panel's line follows each save."""
        self._project_note = "" if error is None else f"Not saved: {error}"
        self._show_project()

    def _suggested_path(self) -> str:
        writer = self.autosave.writer
        if writer is not None:
            return str(writer.folder)
        scene = self._scene_path()
        return str(pj.default_project_path(scene) if scene is not None else Path.cwd() / f"scene{pj.SUFFIX}")

    def _scene_path(self) -> Path | None:
        """The file the shown scene was read from, or None (the demo, an uploaded scene)."""
        version, path = self._scene_file
        return path if version == self.session.state.scene_version else None

    def _typed_path(self, tab: Tab, *, new: bool) -> Path:
        text = str(tab.gui["project_path"].value).strip()
        if not text:
            raise SagoError("type the project's folder first (Project folder)")
        path = Path(text).expanduser()
        if not path.is_absolute():
            writer, scene = self.autosave.writer, self._scene_path()
            base = writer.folder.parent if writer is not None else scene.parent if scene is not None else Path.cwd()
            path = base / path
        if new and path.suffix != pj.SUFFIX:
            path = path.with_name(path.name + pj.SUFFIX)
        return path

    # -- the buttons ---------------------------------------------------------------------------------------
    def new_project(self, tab: Tab) -> None:
        """*New project*: an empty project on the scene shown, at the typed folder."""
        folder = self._typed_path(tab, new=True)
        with self._project_lock:
            now = self.session.snapshot()
            scene = now.pool if now.pool.n == now.base else now.pool.subset(np.arange(now.base))
            history = pj.fresh_history(scene)
            writer = pj.ProjectWriter.create(folder, self._scene_path(), history)
            self._switch(writer, history, self._scene_path())
        tab.client.add_notification("New project", f"{writer.name}: {writer.folder}", auto_close_seconds=4.0)

    def save_project_as(self, tab: Tab) -> None:
        """*Save as*: the session, history included, into a new project at the typed folder; saving goes
        on there."""
        folder = self._typed_path(tab, new=True)
        with self._project_lock:
            writer = pj.ProjectWriter.create(folder, self._scene_path(), self.session.snapshot())
            self.autosave.flush(2.0)  # the edits so far reach the project being left too
            self.autosave.attach(writer)
            self._project_note = ""
        self._show_project()
        for other in self.app.tabs():
            other.gui["project_path"].value = str(writer.folder)
        tab.client.add_notification("Saved", f"{writer.name}: {writer.folder}", auto_close_seconds=4.0)

    def open_project(self, tab: Tab) -> None:
        """*Open project*: the project at the typed folder, with its scene (read again only when it is
        another file)."""
        from sago_core.scene.io import load_scene

        folder = self._typed_path(tab, new=False)
        if not folder.exists() and folder.with_name(folder.name + pj.SUFFIX).exists():
            folder = folder.with_name(folder.name + pj.SUFFIX)
        current = self.autosave.writer
        if current is not None and current.folder == folder.resolve():
            raise SagoError(f"{folder}: already open")
        note = tab.client.add_notification("Opening", str(folder), loading=True, with_close_button=False)
        try:
            with self._project_lock:
                info, doc = pj.read_manifest(folder)
                writer = pj.ProjectWriter.open(info.path)
                try:
                    shown = self.session.snapshot()
                    same = current is not None and current.scene.sha256 == info.scene.sha256 and shown.base == info.scene.gaussians
                    if same:  # the scene in memory is that file: no need to read it again
                        scene = shown.pool if shown.pool.n == shown.base else shown.pool.subset(np.arange(shown.base))
                    else:
                        info = pj.check_scene(info)
                        scene = load_scene(info.scene.path)
                    history = pj.read_history(info, doc, scene)
                except BaseException:
                    writer.close()
                    raise
                self._switch(writer, history, info.scene.path, reframe=not same)
        finally:
            note.remove()
        tab.client.add_notification("Project opened", f"{writer.name}: {len(history.state.objects)} objects", auto_close_seconds=4.0)

    def _switch(self, writer: pj.ProjectWriter, history: History, scene_path: Path | None, *, reframe: bool = False) -> None:
        """The session becomes ``history``, saved into ``writer`` from now on; every tab's prompt,
        overlays and drag are cleared (and its camera framed on the scene when it is another)."""
        from sago_core.scene.up import estimate_up

        self.autosave.flush(2.0)  # the edits so far reach the project being left
        self.autosave.detach()
        up = estimate_up(history.pool) if reframe else None
        self.session.restore(history, up=up)
        self._scene_file = (self.session.state.scene_version, scene_path)
        self.autosave.attach(writer)
        self._project_note = ""
        for other in self.app.tabs():
            self.app.forget_scene(other)
            other.gui["project_path"].value = str(writer.folder)
            if reframe:
                self.app.viewport.look_at_scene(other, up, view_direction(history.pool, up))
        self._show_project()

    # -- colour by object ----------------------------------------------------------------------------------
    def _set_colour(self, tab: Tab, on: bool) -> None:
        with self.app.draw_lock:
            tab.view.colour_by_object = on
            if not tab.view.server:  # the splat view: the objects' splats are sent again in their hues
                self.app.nodes.clear(tab)
                self.app.nodes.sync(tab, self.session.state)
        self.app.viewport.rerender(tab)

    def hued_frame(self, tab: Tab, frame: Frame) -> Frame:
        """A server-rendered frame of ``tab`` in the *Colour by object* view (unchanged when it is off,
        or when the scene changed since it was drawn: the next frame is)."""
        import dataclasses

        if not tab.view.colour_by_object or frame.index is None:
            return frame
        view = self.app.viewport.drawn_content(tab)[0]
        if not isinstance(frame.token, tuple) or frame.token[0] is not view.state:
            return frame
        selected = self.session.client(tab.id).selected
        return dataclasses.replace(frame, rgb=hued(frame.rgb, frame.index, view.owners, skip=selected))
