"""Meshcat helpers: start a server, record a replay, draw rope polylines and plan trees."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def start_meshcat(port: int | None = None):
    """Drake's Meshcat server on localhost (prints nothing; see ``meshcat.web_url()``)."""
    from pydrake.geometry import Meshcat, MeshcatParams

    params = MeshcatParams()
    params.host = "localhost"
    if port is not None:
        params.port = port
    return Meshcat(params)


def save_recording(station, path) -> Path:
    """Stop the station's MeshcatVisualizer recording, publish it and write the
    self-contained HTML replay (Meshcat StaticHtml) to ``path``."""
    vis = station.visualizer
    if vis is None:
        raise RuntimeError("this station was built without Meshcat; pass a meshcat to record")
    vis.StopRecording()
    vis.PublishRecording()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from focus_drake.data import atomic_write_bytes

    atomic_write_bytes(path, station.meshcat.StaticHtml().encode())
    return path


def draw_rope(meshcat, name: str, points, rgba=(0.1, 0.8, 0.2, 1.0), line_width: float = 3.0):
    """A rope (N, 3) as a polyline at ``name`` in Meshcat."""
    from pydrake.geometry import Rgba

    pts = np.asarray(points, float).reshape(-1, 3).T
    meshcat.SetLine(name, pts, line_width, Rgba(*rgba))


def draw_segments(meshcat, name: str, starts, ends, rgba=(0.3, 0.3, 0.9, 0.6), line_width=1.0):
    """Many line segments (for an RRT tree): ``starts``/``ends`` are (M, 3)."""
    from pydrake.geometry import Rgba

    starts, ends = np.asarray(starts, float), np.asarray(ends, float)
    if len(starts):
        meshcat.SetLineSegments(name, starts.T, ends.T, line_width, Rgba(*rgba))


def look_at(meshcat, camera, target) -> None:
    """Point Meshcat's camera from ``camera`` at ``target`` (world, metres)."""
    meshcat.SetCameraPose(np.asarray(camera, float), np.asarray(target, float))


def default_view(meshcat, scenario) -> None:
    """A three-quarter view of the scene's workspace (used for live views and replays)."""
    lo = np.asarray(scenario.workspace.lower, float)
    hi = np.asarray(scenario.workspace.upper, float)
    centre = 0.5 * (lo + hi)
    span = float(np.max(hi - lo))
    if getattr(scenario, "robot", None) is not None:
        # From the front right of the engine bay, looking back at the robot.
        look_at(meshcat, centre + np.array([1.1, -1.0, 0.6]) * span, centre - [0.1, 0.0, 0.15])
    else:
        look_at(meshcat, centre + np.array([1.0, 0.8, 0.6]) * span * 0.9, centre)


def add_visualizer(builder, scene_graph, meshcat, scenario):
    """A MeshcatVisualizer (illustration geometry) with the scene's default view, or None
    without a Meshcat."""
    if meshcat is None:
        return None
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role

    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat, MeshcatVisualizerParams(role=Role.kIllustration))
    default_view(meshcat, scenario)
    return visualizer
