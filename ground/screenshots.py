"""Screenshots of a recording in Rerun's own native viewer, headless.

The viewer (the ``rerun`` executable of rerun-sdk) runs without a window through
:class:`rerun.experimental.ViewerClient` (``spawn(headless=True)``); it needs a Vulkan
driver, which on a machine without a GPU is Mesa's software rasteriser lavapipe (Debian:
``apt-get install mesa-vulkan-drivers``). :func:`viewer_unavailable` says why the viewer
cannot run here, so a test can skip with the reason.
"""

from __future__ import annotations

import glob
import os
import shutil
import socket
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

#: Where Debian's Mesa puts its Vulkan driver manifests (lavapipe is ``lvp_icd*.json``).
VULKAN_ICD_GLOBS = ("/usr/share/vulkan/icd.d/*.json", "/etc/vulkan/icd.d/*.json")


def rerun_executable() -> str | None:
    """The ``rerun`` viewer next to this Python (a venv's bin), else on PATH."""
    here = Path(sys.executable).with_name("rerun")
    return str(here) if here.exists() else shutil.which("rerun")


def viewer_unavailable() -> str | None:
    """Why the headless native viewer cannot run here, or None when it can."""
    if rerun_executable() is None:
        return "no rerun viewer executable (rerun-sdk's `rerun`) next to Python or on PATH"
    if not any(glob.glob(g) for g in VULKAN_ICD_GLOBS) and not os.environ.get("VK_ICD_FILENAMES"):
        return ("no Vulkan driver: install Mesa's software driver (Debian: apt-get install "
                "mesa-vulkan-drivers)")
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class Shot:
    """One screenshot: the view's name and class, and the PNG's path."""

    view: str
    view_class: str
    path: Path


class HeadlessViewer:
    """A headless native viewer with one recording open (use :func:`headless_viewer`)."""

    def __init__(self, client: object) -> None:
        self.client = client

    def open(self, rrd: Path, timeout_s: float = 60.0) -> str:
        """Open ``rrd`` and wait until it has loaded and its blueprint's views exist."""
        c = self.client
        result = c.open(str(Path(rrd).resolve()))  # type: ignore[attr-defined]
        deadline = time.monotonic() + timeout_s
        while True:
            state = c.get_state()  # type: ignore[attr-defined]
            if not state.loading and state.views and not result.loading:
                break
            if time.monotonic() > deadline:
                raise TimeoutError(f"the viewer did not finish loading {rrd} in {timeout_s} s")
            time.sleep(0.2)
            result.loading = []
        return str(state.active_recording)

    def views(self) -> list:
        return list(self.client.get_state().views)  # type: ignore[attr-defined]

    def set_time_s(self, timeline: str, t_s: float) -> None:
        self.client.set_time(timeline, duration=float(t_s),  # type: ignore[attr-defined]
                             play_state="paused")

    def shoot(self, out_dir: Path, tag: str, *, views: Sequence[str] | None = None,
              settle_s: float = 1.0) -> list[Shot]:
        """Screenshots of the whole viewer (``<tag>-viewer.png``) and of every visible view
        (or those named in ``views``), as ``<tag>-<view name>.png``."""
        out_dir = Path(out_dir).resolve()
        out_dir.mkdir(parents=True, exist_ok=True)
        time.sleep(settle_s)  # let the viewer paint the new time (and upload textures)
        c = self.client
        shots = [Shot("viewer", "viewer", out_dir / f"{tag}-viewer.png")]
        c.save_screenshot(str(shots[0].path))  # type: ignore[attr-defined]
        for v in self.views():
            if not v.visible or (views is not None and v.name not in views):
                continue
            path = out_dir / f"{tag}-{_slug(v.name)}.png"
            try:
                c.save_screenshot(str(path), view_id=v.view_id)  # type: ignore[attr-defined]
            except ConnectionError:  # a view behind another tab is not painted
                continue
            shots.append(Shot(v.name, v.view_class, path))
        return shots


def _slug(name: str) -> str:
    keep = "".join(ch if ch.isalnum() else "-" for ch in name.lower())
    return "-".join(part for part in keep.split("-") if part)


@contextmanager
def headless_viewer() -> Iterator[HeadlessViewer]:
    """Spawn a headless native viewer on a free port; quit it on exit."""
    from rerun.experimental import ViewerClient

    exe = rerun_executable()
    client = ViewerClient.spawn(headless=True, port=free_port(), hide_welcome_screen=True,
                                executable_path=exe)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                client.get_state()
                break
            except Exception:  # noqa: BLE001 - not listening yet
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        yield HeadlessViewer(client)
    finally:
        client.quit()
