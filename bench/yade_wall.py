"""Yade reference for the wall_ball scene (run by bench/bench_edem.py, or by hand):

    yade-batch is not needed; run:  yade -n -j 2 -x bench/yade_wall.py POSITIONS.txt [STEPS] [DT]

POSITIONS.txt: one "x y z r" line per element (written by bench_edem.py from our own
packing of the 2048-element wall, so both codes simulate the same spheres). The model is
Yade's standard bonded-sphere law (CohFrictMat + Law2_ScGeom6D_CohFrictPhys_CohesionMoment,
cohesive bonds between initially touching spheres, interactionDetectionFactor 1.2 so the
bond network resembles our Delaunay springs), a floor (wall), gravity and a rigid steel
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
    InsertionSortCollider([Bo1_Sphere_Aabb(aabbEnlargeFactor=1.2), Bo1_Wall_Aabb()], verletDist=-0.1),
    InteractionLoop(
        [Ig2_Sphere_Sphere_ScGeom6D(interactionDetectionFactor=1.2), Ig2_Wall_Sphere_ScGeom()],
        [Ip2_CohFrictMat_CohFrictMat_CohFrictPhys(setCohesionNow=True, setCohesionOnNewContacts=False)],
        [Law2_ScGeom6D_CohFrictPhys_CohesionMoment(useIncrementalForm=True), Law2_ScGeom_FrictPhys_CundallStrack()],
    ),
    NewtonIntegrator(gravity=(0, 0, -9.81), damping=0.1),
]
O.dt = dt
O.run(10, True)  # build the bonds (first steps) before timing
t = time.time()
O.run(steps, True)
el = time.time() - t
print(f"YADE elements={n} steps={steps} seconds={el:.4f} element_steps_per_s={n * steps / el:.1f}", flush=True)
import os
os._exit(0)
