"""The web viewer: a Dash app over what the pipeline wrote into a scan (``leafprobe view``)."""

from leafprobe.viewer._app import create_app
from leafprobe.viewer._data import LeafView, ScanView, load_scan_view

__all__ = ["create_app", "load_scan_view", "ScanView", "LeafView"]
