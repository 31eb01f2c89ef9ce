"""Repeated impacts for soak runs: a steel ball (re)launched at the target every period.

Contract
--------
``RepeatedImpact(node)`` declares the node parameters ``impact_period_s`` (s of simulated
time between launches; 0 = off), ``impact_origin`` (m), ``impact_velocity`` (m/s),
``impact_radius`` (m) and ``impact_spread`` (m) and refuses a malformed origin or velocity.
``step(sim, publish_geometry)`` is called before each frame is advanced: when a launch is
due it spawns the ball the first time (and calls ``publish_geometry``, since the scene
grew) and afterwards puts the same ball back at the origin with the launch velocity, so
a long run never grows the scene. Launch n is offset in x and z by up to
``impact_spread`` along golden-ratio sequences (deterministic, evenly spread).
``launches`` counts the launches.
"""
from __future__ import annotations

import math

from .params import ParameterError, declare

PARAMS = ("impact_period_s", "impact_origin", "impact_velocity", "impact_radius", "impact_spread")


class RepeatedImpact:
    def __init__(self, node):
        self.period = declare(node, "impact_period_s", 0.0, "simulated time between repeated impacts "
                              "(0 = none): a steel ball is (re)launched from impact_origin with "
                              "impact_velocity every period (soak runs)", 0.0, 1e6, unit="s")
        self.origin = declare(node, "impact_origin", [0.0, -0.4, 0.2], "where the repeated-impact ball "
                              "starts (3 finite numbers)", unit="m")
        self.velocity = declare(node, "impact_velocity", [0.0, 15.0, 0.0], "its velocity at launch "
                                "(3 finite numbers)", unit="m/s")
        self.radius = declare(node, "impact_radius", 0.05, "its radius", 1e-3, 10.0, unit="m")
        self.spread = declare(node, "impact_spread", 0.0, "launch n is offset in x and z by up to "
                              "this much (a low-discrepancy sequence), so the impacts cover the target",
                              0.0, 1e3, unit="m")
        for nm, v in (("impact_origin", self.origin), ("impact_velocity", self.velocity)):
            if len(v) != 3 or not all(math.isfinite(float(x)) for x in v):
                raise ParameterError(f"{nm}: expected 3 finite numbers, got {list(v)}")
        self._oid = None
        self._next = 0.0
        self.launches = 0

    def step(self, sim, publish_geometry) -> None:
        if self.period <= 0 or sim.sim_time < self._next - 1e-12:
            return
        self._launch(sim, publish_geometry)
        self._next += self.period

    def _launch(self, sim, publish_geometry) -> None:
        k, sp = self.launches, self.spread
        dx = sp * (2.0 * ((k * 0.6180339887) % 1.0) - 1.0)
        dz = sp * (2.0 * ((k * 0.7548776662) % 1.0) - 1.0)
        o = (float(self.origin[0]) + dx, float(self.origin[1]), float(self.origin[2]) + dz)
        v = tuple(float(x) for x in self.velocity)
        if self._oid is None:
            self._oid = sim.spawn_rigid_sphere(o, self.radius, velocity=v, name="repeated_impact")
            publish_geometry()
        else:
            i = sim.objects[self._oid].first
            st = sim.state
            st.pos[i], st.vel[i], st.omega[i] = o, v, 0.0
        self.launches += 1
