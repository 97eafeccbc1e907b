"""A self-contained HTML replay of a pour (Meshcat recording -> ``meshcat.StaticHtml()``).

The MeshcatVisualizer records the containers and the plant; the water is drawn on top as two
boxes whose heights follow the volumes (the controlled container's water is drawn as a level
box in the container's frame: a visual cue, not the tilted free surface). Set
``DRAKE_ALLOW_NETWORK=meshcat`` to keep Meshcat while blocking downloads.
"""

from __future__ import annotations

from pathlib import Path


from focus_drake.data import atomic_write_bytes
from focus_drake.water.water_model import CONTROL, TARGET

DEFAULT_POUR = (
    (0.25, 0.0, 0.0),   # move next to the target
    (0.25, 0.0, 1.2),   # tilt until the water reaches the lip and flows
    (0.25, 0.0, 1.7),   # steeper to empty the container
    (0.25, 0.0, 0.0),   # back upright
)

WATER_COLOR = (0.2, 0.45, 1.0, 0.7)


def record_pour(scenario, out_html: str | Path, actions=DEFAULT_POUR) -> dict:
    """Execute ``actions`` (x, y, angle) in the scenario and write an HTML replay to ``out_html``.

    Returns the final volumes as fractions {"control", "target", "spilled"} and the list of
    transitions' contact flags.
    """
    from pydrake.geometry import Box, Meshcat, Rgba
    from pydrake.math import RigidTransform, RotationMatrix

    from focus_drake.water.env import WaterEnvironment

    meshcat = Meshcat()
    env = WaterEnvironment(scenario, meshcat=meshcat)
    s = env.scenario
    c, tg = s.container, s.target
    color = Rgba(*WATER_COLOR)
    # Unit-height boxes scaled in z by the water level (scale is a recordable property).
    meshcat.SetObject("/water/control/box", Box(c.width, c.depth, 1.0), color)
    meshcat.SetObject("/water/target/box", Box(tg.width, tg.depth, 1.0), color)
    meshcat.SetTransform("/water/target", RigidTransform(list(tg.position)))
    area_c, area_t = c.width * c.depth, tg.width * tg.depth

    def draw(e, t):
        x = e._state_port.Eval(e.context)
        vol = e._water_port.Eval(e.context)
        level_c = max(vol[CONTROL] / area_c, 1e-6)
        level_t = max(vol[TARGET] / area_t, 1e-6)
        pose = RigidTransform(RotationMatrix.MakeYRotation(x[3]), x[:3])
        meshcat.SetTransform("/water/control", pose, t)
        meshcat.SetTransform("/water/control/box", RigidTransform([0.0, 0.0, 0.5 * level_c]), t)
        meshcat.SetProperty("/water/control/box", "scale", [1.0, 1.0, level_c], t)
        meshcat.SetTransform("/water/target/box", RigidTransform([0.0, 0.0, 0.5 * level_t]), t)
        meshcat.SetProperty("/water/target/box", "scale", [1.0, 1.0, level_t], t)

    env.scene.visualizer.StartRecording(set_transforms_while_recording=False)
    env.reset()
    draw(env, 0.0)
    env.tick_callback = lambda e: draw(e, e.context.get_time())
    contacts = []
    for action in actions:
        tr = env.step(action)
        if not tr.feasible:
            raise ValueError(f"record_pour: action {action} refused: {tr.reason}")
        contacts.append(tr.contact)
    env.tick_callback = None
    env.scene.visualizer.StopRecording()
    env.scene.visualizer.PublishRecording()
    atomic_write_bytes(Path(out_html), meshcat.StaticHtml().encode())
    v = env.volumes()
    return {"control": float(v[0]), "target": float(v[1]), "spilled": float(v[2]), "contact": contacts}


def main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description="Write an HTML replay of a pour.")
    parser.add_argument("--scenario", default="source_watering", help="scenario file or shipped name")
    parser.add_argument("--out", default="pour.html", help="output HTML file")
    args = parser.parse_args(argv)
    result = record_pour(args.scenario, args.out)
    print(f"wrote {args.out}: " + ", ".join(f"{k} {v}" for k, v in result.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
