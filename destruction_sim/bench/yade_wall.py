"""Yade reference for the wall_ball scene (run by bench_edem and dsim bench, or by hand; a
script for Yade's interpreter, never imported by destruction_sim):

    yade -n -j 2 -x yade_wall.py POSITIONS.txt [STEPS] [DT] [noball] [pairs=PAIRS.txt]

POSITIONS.txt: one "x y z r" line per element (written from our own packing of the
2048-element wall, so both codes simulate the same spheres). PAIRS.txt: one "a b" line per
pore spring (0-based element indices); Yade then bonds exactly those pairs, at rest at
their present distance, so both codes carry the same bond network (issue 7 asks for the
same bond count within 10%). Without pairs=, Yade bonds the spheres closer than 1.2 (r1 + r2)
(interactionDetectionFactor), its usual set-up: 5189 bonds on this wall against our
11031 Delaunay springs. The model is Yade's standard bonded-sphere law (CohFrictMat +
Law2_ScGeom6D_CohFrictPhys_CohesionMoment), a floor (wall), gravity and a rigid steel
ball of radius 0.15 m at 20 m/s. Prints one line: "YADE elements=N steps=S seconds=T
element_steps_per_s=X".
"""
import sys
import time

from yade import O, utils  # noqa: F401  (yade injects these when run as a script)
from yade.wrapper import (CohFrictMat, ForceResetter, InsertionSortCollider, Bo1_Sphere_Aabb, Bo1_Wall_Aabb,
                          InteractionLoop, Ig2_Sphere_Sphere_ScGeom6D, Ig2_Wall_Sphere_ScGeom,
                          Ip2_CohFrictMat_CohFrictMat_CohFrictPhys, Law2_ScGeom6D_CohFrictPhys_CohesionMoment,
                          Law2_ScGeom_FrictPhys_CundallStrack, Ip2_FrictMat_FrictMat_FrictPhys, FrictMat,
                          NewtonIntegrator, GlobalStiffnessTimeStepper)

args = [a for a in sys.argv[1:] if not a.startswith("-")]
# pairs=FILE: "a b" element-index lines; Yade bonds exactly these pairs (our pore springs),
# so both codes carry the same bond network. Without it, Yade bonds the spheres closer
# than interactionDetectionFactor (r1 + r2), its usual set-up.
pairs_path = next((a[len("pairs="):] for a in args if a.startswith("pairs=")), None)
bond_factor = 1.0 if pairs_path else 1.2   # with pairs= new contacts are plain touching ones
args = [a for a in args if not a.startswith("pairs=")]
path = args[0]
steps = int(args[1]) if len(args) > 1 else 2000
dt = float(args[2]) if len(args) > 2 else 1.0 / 12000.0
with_ball = not (len(args) > 3 and args[3] == "noball")

conc = O.materials.append(CohFrictMat(young=3e7, poisson=0.25, density=2400, frictionAngle=0.5,
                                      normalCohesion=1e6, shearCohesion=1e6, momentRotationLaw=True,
                                      isCohesive=True, label="concrete"))
steel = O.materials.append(CohFrictMat(young=2e8, poisson=0.3, density=7850, frictionAngle=0.3,
                                       isCohesive=False, label="steel"))
n = 0
with open(path) as f:
    for line in f:
        x, y, z, r = map(float, line.split())
        O.bodies.append(utils.sphere((x, y, z), r, material=conc))
        n += 1
O.bodies.append(utils.wall(0.0, axis=2, material=steel))
ball = utils.sphere((0.0, -0.6, 0.5), 0.15, material=steel)
ball.state.vel = (0.0, 20.0, 0.0)
if with_ball:
    O.bodies.append(ball)

O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb(aabbEnlargeFactor=bond_factor, label="bo1"), Bo1_Wall_Aabb()],
                          verletDist=-0.1),
    InteractionLoop(
        [Ig2_Sphere_Sphere_ScGeom6D(interactionDetectionFactor=bond_factor, label="ig2"), Ig2_Wall_Sphere_ScGeom()],
        [Ip2_CohFrictMat_CohFrictMat_CohFrictPhys(setCohesionNow=not pairs_path, setCohesionOnNewContacts=False,
                                                  label="ip2")],
        [Law2_ScGeom6D_CohFrictPhys_CohesionMoment(useIncrementalForm=True), Law2_ScGeom_FrictPhys_CundallStrack()],
    ),
    NewtonIntegrator(gravity=(0, 0, -9.81), damping=0.1),
]
O.dt = dt
if pairs_path:
    with open(pairs_path) as f:
        for line in f:
            a, b = map(int, line.split())
            # a cohesive bond at the present distance (resetDisp: no initial force), as
            # our pore spring is at rest when created
            # (what Ip2's setCohesionNow does, plus unp = present penetration)
            i = utils.createInteraction(a, b)
            ph = i.phys
            rmin = min(O.bodies[a].shape.radius, O.bodies[b].shape.radius)
            ph.cohesionBroken = False
            ph.normalAdhesion = O.materials[conc].normalCohesion * rmin ** 2
            ph.shearAdhesion = O.materials[conc].shearCohesion * rmin ** 2
            ph.unp = i.geom.penetrationDepth
            ph.initCohesion = True
            ph.momentRotationLaw = True
O.run(10, True)  # build the bonds (first steps) before timing
t = time.time()
O.run(steps, True)
el = time.time() - t
print(f"YADE elements={n} steps={steps} seconds={el:.4f} element_steps_per_s={n * steps / el:.1f}", flush=True)
import os
os._exit(0)
