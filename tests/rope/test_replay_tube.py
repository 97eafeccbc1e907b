"""The planned rope of a replay is a tube (a triangle mesh as thick as a rope), not a Meshcat
line, which a browser draws 1 px wide whatever its width (issue 29 item 7)."""

from __future__ import annotations

import numpy as np

from focus_drake.viz import tube_mesh


def test_a_tube_rings_every_point_at_its_radius():
    t = np.linspace(0.0, 1.0, 25)
    points = np.column_stack([t, 0.2 * np.sin(3 * t), 0.1 * t ** 2])  # a bent rope
    vertices, faces = tube_mesh(points, radius=0.008, sides=8)
    assert vertices.shape == (3, 25 * 8) and faces.shape == (3, 2 * 24 * 8)
    assert faces.dtype == np.int32 and faces.min() == 0 and faces.max() == 25 * 8 - 1
    rings = vertices.T.reshape(25, 8, 3)
    assert np.allclose(np.linalg.norm(rings - points[:, None], axis=2), 0.008)
    # each ring is perpendicular to the rope's direction there (no sheared rings)
    tangent = np.gradient(points, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    assert np.abs(np.einsum("nsk,nk->ns", rings - points[:, None], tangent)).max() < 1e-9
    # parallel transport: neighbouring rings are not twisted against each other
    step = np.linalg.norm(rings[1:] - rings[:-1], axis=2)
    assert step.max() < 2 * np.linalg.norm(np.diff(points, axis=0), axis=1).max()


def test_a_vertical_rope_and_a_single_point():
    vertices, faces = tube_mesh(np.array([[0, 0, 0], [0, 0, 0.5], [0, 0, 1.0]]), 0.01, sides=6)
    assert vertices.shape == (3, 18) and np.all(np.isfinite(vertices))
    vertices, faces = tube_mesh(np.zeros((1, 3)), 0.01)
    assert faces.shape == (3, 0)
    # a repeated point (a tool that did not move) is one ring: the tube keeps its radius
    repeated = np.array([[0, 0, 0], [0, 0, 0], [0.5, 0, 0], [1.0, 0, 0]])
    vertices, faces = tube_mesh(repeated, 0.01, sides=6)
    rings = vertices.T.reshape(3, 6, 3)
    assert np.allclose(np.linalg.norm(rings - repeated[1:, None], axis=2), 0.01)


def test_the_rope_replay_draws_the_planned_rope_as_a_mesh():
    from pydrake.geometry import Meshcat, MeshcatParams

    from focus_drake.domains.base import get_domain
    from focus_drake.rope import replay

    class Recording:
        """A Meshcat that remembers which kind of object each path got."""

        def __init__(self):
            self.meshcat, self.kinds = Meshcat(MeshcatParams(port=None)), {}

        def SetTriangleMesh(self, path, vertices, faces, rgba):
            self.kinds[path] = ("mesh", vertices.shape[1])
            self.meshcat.SetTriangleMesh(path, vertices, faces, rgba)

        def SetLine(self, path, *args):
            self.kinds[path] = ("line",)

    recording = Recording()
    domain = get_domain("rope")
    state = np.zeros(domain.state_dim)
    state[:75] = np.column_stack([np.linspace(0.4, 1.2, 25), np.zeros(25), np.full(25, 0.5)]).ravel()
    replay._draw_planned_rope_of(domain)(recording, "/focus/plan_0/planned_rope_000", state)
    assert recording.kinds == {"/focus/plan_0/planned_rope_000": ("mesh", 25 * 8)}
    assert recording.meshcat.HasPath("/focus/plan_0/planned_rope_000")
