# YADE's side of bench/yade_femxdem's REV call cost (README.md there): msFEM3D's RVE step,
# timed on a periodic packing of N spheres with the contact law of fe2dem_s100k.toml.
#
#   source work/env.sh && YR_N=100 yade -n -x rev3d_yade.py < /dev/null
#
# Settings: YR_N (spheres, 100), YR_SEED (1), YR_CALLS (10), YR_INC (axial strain
# increment per call, 1e-3), YR_LATERAL (0.3), YR_OUT (CSV, rev3d_yade_N<N>.csv).
# The packing: FrictMat spheres, radii 0.18-0.42 mm (rMean 0.3 mm, rRelFuzz 0.4), E chosen
# so that kn = 2 E R1 R2 / (R1 + R2) is 1.8e4 N/m at two mean radii (E = 6e7 Pa), poisson
# 0.8 (ks = 0.8 kn), density 2700; compacted without friction by PeriTriaxController to an
# isotropic 100 kPa (as examples/FEMxDEM/prepareRVE.py does in 2D), then friction
# tan(0.5 rad) = 0.546 (prepareRVE.py's setContactFriction(0.5)) and the cell at rest.
# The call is simDEM.shear3D (the strain increment in ns = max(1e5 |de|max, 2) DEM steps
# at constant velocity gradient, no relaxation) then simDEM.getStressAndTangent3D, on the
# committed scene string, each call committed (a converged FE2 path): per call the wall
# and CPU time of the two and of the DEM steps alone (O.run on the loaded scene), the DEM
# steps, YADE's unbalancedForce() at the end of those and the stress. The prepared packing
# is saved (pack3d_N<N>_seed<seed>.yade.gz) and loaded by later runs.
from __future__ import print_function

import math
import os
import time

import numpy
from yade import pack
from simDEM import shear3D, getStressAndTangent3D

env = os.environ.get
N = int(env('YR_N', '100'))
seed = int(env('YR_SEED', '1'))
calls = int(env('YR_CALLS', '10'))
inc = float(env('YR_INC', '1e-3'))
lateral = float(env('YR_LATERAL', '0.3'))
out = env('YR_OUT', 'rev3d_yade_N%d.csv' % N)
rmean, fuzz = 3e-4, 0.4
young = 1.8e4 / rmean  # kn = E R at equal radii R = rmean
O.materials.append(FrictMat(young=young, poisson=.8, frictionAngle=0., density=2700.))
L = (N * 4. / 3. * math.pi * rmean ** 3 * (1 + fuzz ** 2) / 0.25) ** (1. / 3.)
sp = pack.SpherePack()
sp.makeCloud(minCorner=(0, 0, 0), maxCorner=(L, L, L), rMean=rmean, rRelFuzz=fuzz, num=N,
             periodic=True, seed=seed)
sp.toSimulation()
O.cell.hSize = Matrix3(L, 0, 0, 0, L, 0, 0, 0, L)
O.dt = utils.PWaveTimeStep()  # as prepareRVE.py
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Sphere_Aabb()]),
    InteractionLoop([Ig2_Sphere_Sphere_ScGeom()], [Ip2_FrictMat_FrictMat_FrictPhys()],
                    [Law2_ScGeom_FrictPhys_CundallStrack()]),
    PeriTriaxController(dynCell=True, goal=(-1.e5, -1.e5, -1.e5), stressMask=7,
                        relStressTol=.001, maxUnbalanced=.001, maxStrainRate=(.5, .5, .5),
                        doneHook='O.pause()', label='triax'),
    NewtonIntegrator(damping=.1),
]
packing = 'pack3d_N%d_seed%d.yade.gz' % (N, seed)  # prepared once, then loaded
if os.path.exists(packing):
    O.load(packing)
    prep = 0.0
else:
    t = time.time()
    O.run(2000000, True)
    prep = time.time() - t
    O.engines = O.engines[:3] + O.engines[4:]
    setContactFriction(0.5)
    O.cell.trsf = Matrix3.Identity
    O.cell.velGrad = Matrix3.Zero
    for b in O.bodies:
        b.state.vel = Vector3.Zero
        b.state.angVel = Vector3.Zero
        b.state.refPos = b.state.pos
        b.state.refOri = b.state.ori
    O.save(packing)
s0 = utils.getStress()
print('prepared %d spheres in %.1f s, stress %s, dt %g' % (N, prep, s0.diagonal(), O.dt))
scene = O.sceneToString()
rows = ['call,wall_call,cpu_call,wall_shear,wall_tangent,wall_dem,cpu_dem,dem_steps,particles,'
        'unbalanced,sxx,syy,szz,dt']
de = [lateral * inc, 0, 0, 0, -inc, 0, 0, 0, 0]
for k in range(1, calls + 1):
    t0, c0 = time.time(), time.process_time()
    trial = shear3D((scene, de))
    t1 = time.time()
    getStressAndTangent3D(trial)
    t2, c2 = time.time(), time.process_time()
    # the DEM steps alone, on the same committed scene loaded once
    O.stringToScene(scene)
    ns = int(max(1e5 * numpy.max(numpy.abs(de)), 2))
    O.cell.velGrad = Matrix3(*de) / (ns * O.dt)
    t3, c3 = time.time(), time.process_time()
    O.run(ns, True)
    t4, c4 = time.time(), time.process_time()
    O.cell.velGrad = Matrix3.Zero
    unbalanced = utils.unbalancedForce()  # the loaded state's (forces are not in a scene string)
    s = utils.getStress()
    rows.append('%d,%.6f,%.6f,%.6f,%.6f,%.6f,%.6f,%d,%d,%.6g,%.6g,%.6g,%.6g,%.6g' % (
        k, t2 - t0, c2 - c0, t1 - t0, t2 - t1, t4 - t3, c4 - c3, ns, len(O.bodies), unbalanced,
        s[0, 0], s[1, 1], s[2, 2], O.dt))
    scene = trial
open(out, 'w').write('\n'.join(rows) + '\n')
print('\n'.join(rows))
