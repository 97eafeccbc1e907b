"""A reduced-order water model for the pouring scene, and its Drake LeafSystem.

Drake simulates no fluids, so the water is a handful of volumes advanced by closed-form
hydraulics once per discrete period. Everything below is in SI units (metres, m^3, seconds,
radians) and uses the controlled container's frame C: origin at the centre of its inner floor,
+z up its walls, tilt ``theta`` about the world +y axis (positive theta lowers the +x lip and
pours toward +x; negative theta pours over the -x lip). Inner width W (along x of C), depth D
(along y) and height H.

Equations
---------
**Capacity at a tilt.** The free surface is horizontal in the world. With ``t = tan|theta|``
the volume the container holds when the surface touches its lowest lip (a 2-D cross-section
extruded over D) is::

    V_cap(theta) = D * (W*H - W^2 * t / 2)      if W*t <= H   (surface crosses the floor's far side)
                 = D * H^2 / (2*t)              if W*t >  H   (a triangular wedge is left)
                 = 0                            if |theta| >= pi/2

**Head above the lip.** The excess ``E = V - V_cap`` (0 if negative: no outflow, so an upright
container that is not over-full never pours) is spread over the free surface at lip level, of
length ``L_s = W / cos|theta|`` (first case) or ``H / sin|theta|`` (second case); the head is
``h = E / (D * L_s)``.

**Weir outflow, slowed by viscosity.** A sharp-crested rectangular weir of crest length D::

    q = (2/3) * c_d * f_nu * D * sqrt(2 g) * h^(3/2),      f_nu = 1 / (1 + nu / nu_ref)

With ``h = E / A`` (``A = D * L_s``) this is ``dE/dt = -k E^(3/2)``,
``k = (2/3) c_d f_nu D sqrt(2 g) / A^(3/2)``, integrated exactly over a period ``dt`` at the
period's tilt: ``E(t + dt) = (E^(-1/2) + k dt / 2)^(-2)``. The outflow ``E - E(t + dt)``
never exceeds the excess (unconditionally stable, no overshoot at any dt).

**Ballistic stream.** The stream leaves the lip edge (the lowest top edge of C) with the
lip's velocity plus ``v_exit = sqrt(2 g h / 3)`` (critical-depth velocity over a weir,
``h_c = 2h/3``) along the lip's outward direction ``R_y(theta) * (s, 0, 0)``, ``s = sign(theta)``.
It is a sheet of width D along y, falling as ``z(t) = z0 + vz t - g t^2 / 2``. Where it crosses
a height ``z_l`` (at ``t = (vz + sqrt(vz^2 + 2 g (z0 - z_l))) / g``, ``t = 0`` if the lip is
already below ``z_l``) its centre is at ``(x0 + vx t, y0 + vy t)``. Transit time is neglected:
the volume that leaves in a period arrives in that period.

**Where it lands.** At the height of the plant's top, the part of the sheet over the plant's
square footprint (centre line inside it in x, overlap of the sheet's y-extent in y) is
"poured on the plant": a fraction ``splash`` of it splashes out (spilled), the rest drips into
the target. The remainder is captured by the target if, at the height of the target's rim,
the sheet's centre line is inside the target's opening in x; its y-overlap with the opening is
the captured fraction; everything else is spilled. Water above the target's upright capacity
overflows (spilled).

**Conservation.** Each period moves ``dV = min(outflow, V_control)`` out of the controlled
container and splits it exactly into ``to_target + (dV - to_target)``, so
``V_control + V_target + V_spilled`` equals the initial volume to rounding (~1e-16 per period).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

GRAVITY = 9.81  # m/s^2

# Discrete state layout of WaterSystem.
CONTROL, TARGET, SPILLED, ON_PLANT = 0, 1, 2, 3
WATER_STATE_SIZE = 4


@dataclass(frozen=True)
class ContainerGeometry:
    """Inner dimensions of an open box, metres: width (x), depth (y), height (z)."""

    width: float
    depth: float
    height: float


@dataclass(frozen=True)
class WaterParameters:
    """Parameters of the water model (see the module docstring).

    Attributes:
        viscosity: nu, in units of ``viscosity_ref`` (source 1, target 3).
        viscosity_ref: nu_ref, the viscosity that halves the outflow.
        discharge_coefficient: c_d of the weir (~0.6 for water over a sharp crest).
        splash_fraction: share of the water poured onto the plant that splashes out.
    """

    viscosity: float = 1.0
    viscosity_ref: float = 1.0
    discharge_coefficient: float = 0.6
    splash_fraction: float = 0.5


@dataclass(frozen=True)
class TargetOpening:
    """The static target container: inner-floor centre (x, y, z) and inner dimensions."""

    center: tuple[float, float, float]
    geometry: ContainerGeometry

    @property
    def rim_height(self) -> float:
        return self.center[2] + self.geometry.height


@dataclass(frozen=True)
class PlantFootprint:
    """The plant seen by the stream: a square of half-size ``half_size`` centred at (x, y),
    at height ``top`` (world z of the highest leaves), metres."""

    x: float
    y: float
    half_size: float
    top: float


# -- pure equations --------------------------------------------------------------------------

def capacity(theta: float, g: ContainerGeometry) -> float:
    """V_cap(theta): volume held when the surface touches the lowest lip, m^3."""
    a = abs(theta)
    if a >= 0.5 * math.pi:
        return 0.0
    t = math.tan(a)
    if g.width * t <= g.height:
        return g.depth * (g.width * g.height - 0.5 * g.width * g.width * t)
    return g.depth * g.height * g.height / (2.0 * t)


def surface_length(theta: float, g: ContainerGeometry) -> float:
    """L_s: length of the free surface in the cross-section at lip level, m."""
    a = min(abs(theta), 0.5 * math.pi - 1e-6)
    t = math.tan(a)
    if g.width * t <= g.height:
        return g.width / math.cos(a)
    return g.height / math.sin(a)


def weir_rate_constant(theta: float, g: ContainerGeometry, p: WaterParameters) -> float:
    """k of dE/dt = -k E^(3/2), in m^(-3/2) s^(-1)."""
    area = g.depth * surface_length(theta, g)
    f_nu = 1.0 / (1.0 + p.viscosity / p.viscosity_ref)
    return (2.0 / 3.0) * p.discharge_coefficient * f_nu * g.depth * math.sqrt(2.0 * GRAVITY) / area**1.5


def outflow(volume: float, theta: float, dt: float, g: ContainerGeometry, p: WaterParameters) -> tuple[float, float]:
    """(volume leaving over the lip during dt, head above the lip h at the start), m^3 and m."""
    excess = volume - capacity(theta, g)
    if excess <= 0.0:
        return 0.0, 0.0
    k = weir_rate_constant(theta, g, p)
    remaining = (excess**-0.5 + 0.5 * k * dt) ** -2
    head = excess / (g.depth * surface_length(theta, g))
    return min(excess - remaining, volume), head


def lip_kinematics(q, v, g: ContainerGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World position and velocity of the lowest lip's midpoint, and its outward unit direction.

    q = (x, y, z, theta) and v = their rates (m, rad, m/s, rad/s).
    """
    x, y, z, theta = q
    s = 1.0 if theta >= 0.0 else -1.0
    c, sn = math.cos(theta), math.sin(theta)
    # R_y(theta) applied to the lip point (s W/2, 0, H) of frame C.
    u, h = s * 0.5 * g.width, g.height
    pos = np.array([x + u * c + h * sn, y, z - u * sn + h * c])
    dtheta = v[3]
    vel = np.array([v[0] + dtheta * (-u * sn + h * c), v[1], v[2] + dtheta * (-u * c - h * sn)])
    direction = np.array([s * c, 0.0, -s * sn])
    return pos, vel, direction


def stream_crossing(p0, v0, z_level: float) -> np.ndarray:
    """(x, y) where a ballistic stream from p0 with velocity v0 crosses height z_level."""
    drop = p0[2] - z_level
    if drop <= 0.0:
        return np.array([p0[0], p0[1]])
    t = (v0[2] + math.sqrt(v0[2] * v0[2] + 2.0 * GRAVITY * drop)) / GRAVITY
    return np.array([p0[0] + v0[0] * t, p0[1] + v0[1] * t])


def _overlap_fraction(center: float, width: float, lo: float, hi: float) -> float:
    """Share of the interval [center - width/2, center + width/2] inside [lo, hi]."""
    a, b = center - 0.5 * width, center + 0.5 * width
    return max(0.0, min(b, hi) - max(a, lo)) / width


def route_stream(p0, v0, sheet_width: float, target: TargetOpening, plant: PlantFootprint | None,
                 splash: float) -> tuple[float, float, np.ndarray]:
    """Fractions of the stream (into the target, onto the plant) and the landing point (x, y).

    Fractions are of the volume leaving the lip; the rest is spilled.
    """
    tg = target.geometry
    on_plant = 0.0
    if plant is not None:
        xy = stream_crossing(p0, v0, plant.top)
        if abs(xy[0] - plant.x) <= plant.half_size:
            on_plant = _overlap_fraction(xy[1], sheet_width, plant.y - plant.half_size, plant.y + plant.half_size)
    xy = stream_crossing(p0, v0, target.rim_height)
    captured = 0.0
    if abs(xy[0] - target.center[0]) <= 0.5 * tg.width:
        captured = _overlap_fraction(xy[1], sheet_width, target.center[1] - 0.5 * tg.depth,
                                     target.center[1] + 0.5 * tg.depth)
    # The plant stands inside the target: what drips off it ends up in the target.
    into_target = on_plant * (1.0 - splash) + (1.0 - on_plant) * captured
    return into_target, on_plant, xy


def water_step(volumes, q, v, dt: float, g: ContainerGeometry, p: WaterParameters,
               target: TargetOpening, plant: PlantFootprint | None) -> tuple[np.ndarray, dict]:
    """Advance the volumes [control, target, spilled, on_plant] (m^3) by one period dt.

    Returns the new volumes and the stream (flow rate m^3/s, landing point, on-plant share).
    """
    out = np.array(volumes, dtype=float)
    dv, head = outflow(out[CONTROL], q[3], dt, g, p)
    info = {"flow": dv / dt, "landing": None, "on_plant_fraction": 0.0}
    if dv > 0.0:
        lip, lip_vel, direction = lip_kinematics(q, v, g)
        v0 = lip_vel + math.sqrt(2.0 * GRAVITY * head / 3.0) * direction
        frac_in, frac_plant, landing = route_stream(lip, v0, g.depth, target, plant, p.splash_fraction)
        to_target = dv * frac_in
        out[CONTROL] -= dv
        out[TARGET] += to_target
        out[SPILLED] += dv - to_target
        out[ON_PLANT] += dv * frac_plant
        info.update(landing=landing, on_plant_fraction=frac_plant)
    tg = target.geometry
    overflow = out[TARGET] - tg.width * tg.depth * tg.height
    if overflow > 0.0:
        out[TARGET] -= overflow
        out[SPILLED] += overflow
    return out, info


# -- Drake system ----------------------------------------------------------------------------

class WaterSystem(LeafSystem):
    """The reduced-order water model as a discrete-time Drake system.

    .. pydrake_system::

        name: WaterSystem
        input_ports:
        - container_state
        output_ports:
        - water_volumes

    Input ports:
        container_state (8): controlled container [x, y, z, theta] (m, rad) and their rates
            (m/s, rad/s); the plant's state output for the container's model instance.
    Output ports:
        water_volumes (4): [control, target, spilled, on_plant] in m^3; ``on_plant`` is the
            cumulative volume poured onto the plant (part of it splashed into ``spilled``,
            the rest in ``target``), so control + target + spilled == initial volume.
    State: the same 4 volumes, discrete, updated every ``period`` seconds by
    :func:`water_step`.
    """

    def __init__(self, geometry: ContainerGeometry, parameters: WaterParameters,
                 target: TargetOpening, plant: PlantFootprint | None, initial_volume: float,
                 period: float):
        """The water of one scene (see the class docstring for the ports and the equations)."""
        super().__init__()
        if initial_volume <= 0.0:
            raise ValueError(f"WaterSystem: initial_volume must be > 0, got {initial_volume}")
        if period <= 0.0:
            raise ValueError(f"WaterSystem: period must be > 0, got {period}")
        self.geometry, self.parameters = geometry, parameters
        self.target, self.plant = target, plant
        self.initial_volume, self.period = float(initial_volume), float(period)
        self._container_port = self.DeclareVectorInputPort("container_state", 8)
        init = np.zeros(WATER_STATE_SIZE)
        init[CONTROL] = initial_volume
        self._state_index = self.DeclareDiscreteState(BasicVector(init))
        self.DeclareStateOutputPort("water_volumes", self._state_index)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, discrete_state):
        x = self._container_port.Eval(context)
        volumes = context.get_discrete_state(self._state_index).get_value()
        new, _ = water_step(volumes, x[:4], x[4:], self.period, self.geometry, self.parameters,
                            self.target, self.plant)
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(new)

    def set_volumes(self, context, volumes) -> None:
        """Overwrite the 4 volumes (m^3) in this system's context."""
        context.SetDiscreteState(self._state_index, np.asarray(volumes, dtype=float))
