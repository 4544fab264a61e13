"""Scene files in a tab (``SagoApp.files``): *Open scene file* replaces the scene for every tab,
*Download object* / *Download edited scene* save a file at once in the format chosen beside them."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

from sago_core.errors import SagoError

from .view import view_direction

if TYPE_CHECKING:
    from .server import SagoApp, Tab


class Files:
    """Upload and download for every tab of ``app``."""

    def __init__(self, app: SagoApp) -> None:
        self.app, self.session, self.options = app, app.session, app.options

    def upload(self, tab: Tab) -> None:
        """*Open scene file*: the uploaded file becomes the scene of every tab; a refused one leaves
        only its error on the page."""
        try:
            self._upload(tab)
        except Exception:
            self._close_upload_note(tab)
            raise

    def _close_upload_note(self, tab: Tab) -> None:
        """Closes viser's own "File uploaded successfully" note of a refused upload (it would stand next
        to the red error). viser offers no call for it: a hidden image's error handler in an HTML element
        runs the few lines that click the note's close button."""
        js = (
            "var f=function(){document.querySelectorAll('.mantine-Notification-root,.mantine-Notifications-notification')"
            ".forEach(function(n){if(n.textContent.indexOf('File uploaded successfully')>=0){var b=n.querySelector('button');"
            "if(b){b.click();}n.style.display='none';}});};f();setTimeout(f,200);setTimeout(f,800);setTimeout(f,2000);"
        )
        tab.gui["script"].content = f'<img src="x:{time.perf_counter_ns()}" style="display:none" onerror="{js}">'

    def _upload(self, tab: Tab) -> None:
        from sago_core.scene.io import load_scene

        file = tab.gui["upload"].value
        limit = self.options.max_upload_mb * 1024 * 1024
        if len(file.content) > limit:
            raise SagoError(f"{file.name}: {len(file.content) / 2**20:.0f} MB is over the {self.options.max_upload_mb} MB upload limit; the current scene stays")
        note = tab.client.add_notification("Loading", file.name, loading=True, with_close_button=False)
        try:
            with tempfile.TemporaryDirectory(prefix="sago-upload-") as tmp:
                path = Path(tmp) / Path(file.name or "upload.ply").name
                path.write_bytes(file.content)
                try:
                    scene = load_scene(path)
                except SagoError as e:
                    raise SagoError(f"{str(e).replace(str(path), file.name)}; the current scene stays") from None
            from sago_core.scene.up import estimate_up

            up = estimate_up(scene)
            self.session.load(scene, up=up)
            direction = view_direction(scene, up)
            for other in self.app.tabs():  # every tab now looks at the new scene
                self.app.forget_scene(other)
                self.app.viewport.look_at_scene(other, up, direction)
        finally:
            note.remove()
        tab.client.add_notification("Scene loaded", f"{file.name}: {scene.n:,} Gaussians", auto_close_seconds=4.0)

    def download(self, tab: Tab, object_id: int | None) -> None:
        """One click: the file is saved at once (no link to find in a notification); ``object_id`` None
        is the edited scene."""
        from sago_core.scene.io import FORMATS

        fmt = tab.gui["format"].value
        ext = FORMATS[fmt].extensions[0]
        base = "scene" if object_id is None else self.session.state.object(object_id).name.replace(" ", "_")
        filename = f"{base}{ext}"
        data = self.session.export_bytes(filename, object_id=object_id, format=fmt)
        tab.client.send_file_download(filename, data, save_immediately=True)
