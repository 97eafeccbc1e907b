"""Meshcat helpers: start a server, record a replay, draw rope polylines and plan trees."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only
    from pydrake.geometry import Meshcat


def start_meshcat(port: int | None = None):
    """Drake's Meshcat server on localhost (prints nothing; see ``meshcat.web_url()``). A
    ``port`` another process holds is an InputError ``--port 7123: in use (...)`` (the command
    line checks it before any work: focus_drake.commands.arguments; this covers a port taken since)."""
    from pydrake.geometry import Meshcat, MeshcatParams

    from focus_drake.checks.inputs import MESHCAT_HOST, check_port_free

    params = MeshcatParams()
    params.host = MESHCAT_HOST
    if port is not None:
        params.port = port
    try:
        return Meshcat(params)
    except RuntimeError:
        check_port_free("--port", port)  # names the port when it is the cause
        raise


def save_recording(station, path, frame_points=None, direction=None) -> Path:
    """Stop the station's MeshcatVisualizer recording, publish it and write the
    self-contained HTML replay (Meshcat StaticHtml) to ``path``. With ``frame_points``
    ((N, 3) world points, m: a replay style's state and goal points over the recording) the camera is
    pointed at them first (:func:`frame_scene`; from ``direction`` if given, e.g.
    :func:`clear_view`'s)."""
    vis = station.visualizer
    if vis is None:
        raise RuntimeError("this station was built without Meshcat; pass a meshcat to record")
    vis.StopRecording()
    vis.PublishRecording()
    if frame_points is not None and len(frame_points):
        frame_scene(station.meshcat, station.scenario, frame_points, direction)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from focus_drake.data import atomic_write_bytes

    atomic_write_bytes(path, replay_html(station.meshcat))
    return path


# Appended to every replay: ``replay.html#t=end`` (or ``#t=2.5``, seconds) opens the replay paused
# at its final frame (or at that time) once the recording has loaded; without a fragment it plays
# from the start as before. (Meshcat's viewer is the page's ``viewer``; its animator's ``seek``
# clamps to each clip's duration, so ``Infinity`` is the end.)
SEEK_SCRIPT = """<script>
(function () {
  const wanted = /^#t=(end|[0-9]*[.]?[0-9]+)$/.exec(window.location.hash);
  if (!wanted) return;
  let tries = 0;
  (function seek() {
    const animator = viewer.animator;
    if (!animator.actions || animator.actions.length === 0) {
      if (++tries < 500) setTimeout(seek, 20);  // the recording loads asynchronously
      return;
    }
    animator.pause();
    animator.seek(wanted[1] === "end" ? Infinity : parseFloat(wanted[1]));
  })();
})();
</script>
"""


def replay_html(meshcat: Meshcat) -> bytes:
    """Meshcat's self-contained HTML (``StaticHtml``) with :data:`SEEK_SCRIPT`: open the file
    as ``FILE.html#t=end`` (or ``#t=SECONDS``) to see the recording paused at its final frame
    (or at that time), as a figure or a headless screenshot would want it. Meshcat's world
    axes are hidden in the replay (its red x axis was the only thing near the rope's orange),
    and shown again on the server (``view --run`` serves it live after writing the replay)."""
    meshcat.SetProperty("/Axes", "visible", False)
    html = meshcat.StaticHtml()
    meshcat.SetProperty("/Axes", "visible", True)
    end = html.rfind("</body>")
    if end < 0:
        raise RuntimeError("Meshcat's StaticHtml has no </body>: this pydrake writes replays in a form "
                           "focus_drake.viz.replay_html does not know")
    return (html[:end] + SEEK_SCRIPT + html[end:]).encode()


def replay_line(path, seconds: float) -> str:
    """The line a command prints for a replay it wrote: the file, how long it plays (simulated
    time, s: the replay's timeline) and how to open it paused (:data:`SEEK_SCRIPT`)."""
    return (f"replay: {path} ({seconds:.1f} s; open it as {Path(path).name}#t=end to see its final frame, "
            f"or #t=SECONDS)")


def draw_rope(meshcat: Meshcat, name: str, points, rgba=(0.1, 0.8, 0.2, 1.0), line_width: float = 3.0):
    """A rope (N, 3) as a polyline at ``name`` in Meshcat."""
    from pydrake.geometry import Rgba

    pts = np.asarray(points, float).reshape(-1, 3).T
    meshcat.SetLine(name, pts, line_width, Rgba(*rgba))


def tube_mesh(points, radius: float, sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A tube of ``radius`` (m) along a polyline (N, 3): (vertices (3, N * sides) float64,
    faces (3, 2 * (N - 1) * sides) int32), a ring of ``sides`` vertices at each point, oriented by
    parallel transport of one normal along the tangents (no twist between rings)."""
    pts = np.asarray(points, float).reshape(-1, 3)
    if len(pts) > 1:  # repeated points have no tangent (the first would flatten the whole tube)
        pts = pts[np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9]]
    n = len(pts)
    if n < 2:
        return np.zeros((3, 0)), np.zeros((3, 0), dtype=np.int32)
    tangents = np.gradient(pts, axis=0)
    tangents /= np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-12)
    ref = np.array([0.0, 0.0, 1.0]) if abs(tangents[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normal = np.cross(tangents[0], ref)
    angles = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    rings = np.empty((n, sides, 3))
    for i, t in enumerate(tangents):
        normal = normal - normal.dot(t) * t
        normal /= max(np.linalg.norm(normal), 1e-12)
        binormal = np.cross(t, normal)
        rings[i] = pts[i] + radius * (np.cos(angles)[:, None] * normal + np.sin(angles)[:, None] * binormal)
    ring = np.arange(sides)
    nxt = (ring + 1) % sides
    faces = []
    for i in range(n - 1):
        a, b = i * sides + ring, (i + 1) * sides + ring
        c, d = i * sides + nxt, (i + 1) * sides + nxt
        faces.append(np.stack([a, b, d], axis=1))
        faces.append(np.stack([a, d, c], axis=1))
    return (np.ascontiguousarray(rings.reshape(-1, 3).T),
            np.ascontiguousarray(np.concatenate(faces).T.astype(np.int32)))


def draw_tube(meshcat: Meshcat, name: str, points, radius: float = 0.008,
              rgba=(0.1, 0.8, 0.2, 1.0), sides: int = 8) -> None:
    """A rope (N, 3) as a tube of ``radius`` (m) at ``name``: a triangle mesh, so it is as thick
    on screen as the rope it stands for. A Meshcat line is 1 px whatever its width (WebGL's
    line width, in Chromium and most browsers), too thin to read in a replay."""
    from pydrake.geometry import Rgba

    vertices, faces = tube_mesh(points, radius, sides)
    if faces.shape[1]:
        meshcat.SetTriangleMesh(name, vertices, faces, Rgba(*rgba))


def draw_segments(meshcat: Meshcat, name: str, starts, ends, rgba=(0.3, 0.3, 0.9, 0.6), line_width=1.0):
    """Many line segments (for an RRT tree): ``starts``/``ends`` are (M, 3)."""
    from pydrake.geometry import Rgba

    starts, ends = np.asarray(starts, float), np.asarray(ends, float)
    if len(starts):
        meshcat.SetLineSegments(name, starts.T, ends.T, line_width, Rgba(*rgba))


def look_at(meshcat: Meshcat, camera, target) -> None:
    """Point Meshcat's camera from ``camera`` at ``target`` (world, metres)."""
    meshcat.SetCameraPose(np.asarray(camera, float), np.asarray(target, float))


def default_view(meshcat: Meshcat, scenario) -> None:
    """The scene's view (:func:`scene_view`) of its whole workspace box (live views; replays
    frame what they show instead)."""
    lo = np.asarray(scenario.workspace.lower, float)
    hi = np.asarray(scenario.workspace.upper, float)
    direction, _margin = scene_view(scenario)
    frame_camera(meshcat, np.vstack([lo, hi]), direction, margin=0.9)


def add_visualizer(builder, scene_graph, meshcat: Meshcat | None, scenario):
    """A MeshcatVisualizer (illustration geometry) with the scene's default view, or None
    without a Meshcat."""
    if meshcat is None:
        return None
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role

    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat, MeshcatVisualizerParams(role=Role.kIllustration))
    default_view(meshcat, scenario)
    return visualizer


def frame_camera(meshcat: Meshcat, points, direction=(1.0, 0.8, 0.6), margin: float = 1.25,
                 fov_deg: float = 75.0):
    """Point the camera at the bounding box of ``points`` (N, 3; world, m) from ``direction``,
    far enough that the whole box fits Meshcat's default view (vertical field of view
    ``fov_deg``; the width is larger). Returns (camera position, target)."""
    camera, target = camera_for(points, direction, margin, fov_deg)
    look_at(meshcat, camera, target)
    return camera, target


def camera_for(points, direction, margin: float = 1.25, fov_deg: float = 75.0):
    """(camera position, target) of :func:`frame_camera`, without moving the camera."""
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    target = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.15)
    d = np.asarray(direction, float)
    d /= np.linalg.norm(d)
    distance = margin * radius / np.tan(np.radians(0.5 * fov_deg))
    return target + d * distance, target


def hidden_points(query_object, camera, points, ignore=frozenset(), clearance: float = 0.05,
                  step: float = 0.02) -> np.ndarray:
    """(N,) bool: whether the straight line from ``camera`` to each of ``points`` (N, 3; world,
    m) passes through scene geometry (SceneGraph's proximity geometry: the robot's links, the
    engine bay, obstacles), tested every ``step`` m up to ``clearance`` before the point (the
    point's own holder or surface does not hide it); geometries in ``ignore`` (ids) do not
    count."""
    camera = np.asarray(camera, float)
    hidden = np.zeros(len(points), dtype=bool)
    for k, point in enumerate(np.asarray(points, float).reshape(-1, 3)):
        ray = point - camera
        length = float(np.linalg.norm(ray))
        for s in np.arange(step, length - clearance, step):
            results = query_object.ComputeSignedDistanceToPoint(camera + ray * (s / length), 0.0)
            if any(r.id_G not in ignore for r in results):
                hidden[k] = True
                break
    return hidden


def view_directions(scenario) -> list[np.ndarray]:
    """Viewing directions to choose from, the scene's own (:func:`scene_view`) first, then 16
    around the scene from above (azimuth every 45 degrees, elevations 35 and 55 degrees)."""
    own = scene_view(scenario)[0]
    out = [own / np.linalg.norm(own)]
    for elevation in np.radians([35.0, 55.0]):
        for azimuth in np.radians(np.arange(0.0, 360.0, 45.0)):
            out.append(np.array([np.cos(elevation) * np.cos(azimuth),
                                 np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]))
    return out


def collision_geometries(plant, bodies) -> frozenset:
    """The collision geometry ids of ``bodies`` of ``plant`` (what :func:`clear_view` may ignore)."""
    return frozenset(g for body in bodies for g in plant.GetCollisionGeometriesForBody(body))


def clear_view(station, context, frame_points, must_see, weights=None, ignore=frozenset()) -> np.ndarray:
    """The direction of :func:`view_directions` from which the most of ``must_see`` (M, 3;
    ``weights`` (M,), default 1) is not hidden by the scene (:func:`hidden_points`), the camera
    framing ``frame_points`` as :func:`frame_scene` does; ties go to the earlier direction (the
    scene's own first). ``context``: a root context holding the scene's final state. The
    geometries in ``ignore`` (ids) never count as hiding: a replay passes its style's
    :meth:`~focus_drake.replay_style.ReplayStyle.see_through` (the rope's links, the watering's
    controlled container)."""
    scenario = station.scenario
    must_see = np.asarray(must_see, float).reshape(-1, 3)
    weights = np.ones(len(must_see)) if weights is None else np.asarray(weights, float)
    query = station.GetOutputPort("query_object").Eval(station.GetMyContextFromRoot(context))
    ignore = frozenset(ignore)
    margin = scene_view(scenario)[1]
    best, best_score = None, -1.0
    for direction in view_directions(scenario):
        camera, _target = camera_for(frame_points, direction, margin)
        score = float(weights[~hidden_points(query, camera, must_see, ignore)].sum())
        if score > best_score + 1e-9:
            best, best_score = direction, score
        if best_score >= weights.sum() - 1e-9:
            break  # everything seen
    return best


def scene_view(scenario) -> tuple[np.ndarray, float]:
    """(viewing direction from the target to the camera, framing margin) for a scene: the
    robot's scenes from above the front right of the engine bay, far enough back that the arms
    do not hide the rope (the engine still hides goals under it: goals carry a pin); the
    watering scenes from the side, across the pour (the container moves along x and tilts
    about y, which a view along x saw end-on); others from the front left."""
    if getattr(scenario, "robot", None) is not None:
        return np.array([1.0, -0.6, 1.2]), 1.8
    if getattr(scenario, "domain", None) == "water":
        return np.array([0.3, -1.0, 0.45]), 1.25
    return np.array([1.0, 0.8, 0.6]), 1.25


def scene_view_direction(scenario) -> np.ndarray:
    return scene_view(scenario)[0]


def frame_scene(meshcat: Meshcat, scenario, points, direction=None):
    """:func:`frame_camera` on ``points`` with the scene's view (:func:`scene_view`), or from
    ``direction`` (e.g. :func:`clear_view`'s) at the scene's framing margin."""
    own, margin = scene_view(scenario)
    return frame_camera(meshcat, points, own if direction is None else direction, margin=margin)


def draw_workspace(meshcat: Meshcat, lower, upper, path: str = "/focus/workspace",
                   rgba=(0.3, 0.3, 0.35, 0.8)) -> None:
    """The workspace box [lower, upper] (m) as its 12 edges."""
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8)
             if np.count_nonzero(corners[i] != corners[j]) == 1]
    starts = np.array([corners[i] for i, _ in edges])
    ends = np.array([corners[j] for _, j in edges])
    draw_segments(meshcat, path, starts, ends, rgba=rgba, line_width=1.5)


def draw_goals(meshcat: Meshcat, goals, radius: float, path: str = "/focus/goals",
               rgba=(0.7, 0.25, 0.95, 0.4), names=None, pin: float = 0.4) -> None:
    """A translucent sphere of ``radius`` (m) at each goal point (M, 3), with a vertical pin
    ``pin`` m long above it, topped by a small opaque sphere, so that a goal hidden behind the
    scene (under the engine) can still be found."""
    from pydrake.geometry import Rgba, Sphere
    from pydrake.math import RigidTransform

    for k, goal in enumerate(np.asarray(goals, float).reshape(-1, 3)):
        name = names[k] if names is not None else f"goal_{k:02d}"
        meshcat.SetObject(f"{path}/{name}", Sphere(radius), Rgba(*rgba))
        meshcat.SetTransform(f"{path}/{name}", RigidTransform(goal))
        if pin > 0:
            top = goal + [0.0, 0.0, pin]
            meshcat.SetLine(f"{path}/{name}_pin", np.column_stack([goal, top]), 2.0,
                            Rgba(*rgba[:3], 1.0))
            meshcat.SetObject(f"{path}/{name}_pin_head", Sphere(0.4 * radius), Rgba(*rgba[:3], 1.0))
            meshcat.SetTransform(f"{path}/{name}_pin_head", RigidTransform(top))
