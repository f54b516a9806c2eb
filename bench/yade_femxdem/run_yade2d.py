# YADE FEMxDEM, msFEM2D: the biaxial specimen of Guo's examples/FEMxDEM/biaxialSmooth.py,
# shrunk and instrumented for bench/yade_femxdem (README.md there). Run by run_yade2d.sh:
#
#   cd RUNDIR (holding 0.yade.gz from prepareRVE.py) && yade -n -x run_yade2d.py < /dev/null
#
# Settings from the environment: YB_NX, YB_NY (elements, default 2 x 4), YB_NP (processes,
# 2), YB_CONFINING (sigma3 [Pa], 1e5), YB_STEPS (load steps, 30), YB_VEL (top displacement
# per step [m], -1e-4: 0.1 % of the 0.1 m height), YB_RTOL (msFEM2D's |du|/|u|, 1e-2),
# YB_WALL (stop after this many seconds, after the step in progress; 0 = no limit).
# The same specimen, boundary conditions and solver as biaxialSmooth.py (Q2 elements with
# 2x2 Gauss points, smooth platens, bottom centre pinned, MultiScale(rtol=1e-2,
# usePert=False)); what is added is only recorded: per step the Gauss-point stress and
# strain (saveGauss2D), the Gauss-point and nodal coordinates, the displacement, YADE's
# reaction as biaxialSmooth.py computes it (result/biaxial_surf.dat: strain, force, top
# length, the step's wall and CPU seconds); per DEM call (one per Newton iterate) its
# wall time, CPU time (this process and the pool's workers) and DEM steps; every line msFEM2D prints, with its time.
from __future__ import print_function

import json
import os
import sys
import time

import numpy
from esys.escript import *
from esys.escript.pdetools import Projector
from esys.finley import Rectangle
from msFEM2D import MultiScale
from saveGauss import saveGauss2D

env = os.environ.get
nx, ny = int(env('YB_NX', '2')), int(env('YB_NY', '4'))
nump = int(env('YB_NP', '2'))
confining = -float(env('YB_CONFINING', '1e5'))
steps = int(env('YB_STEPS', '30'))
vel = float(env('YB_VEL', '-1e-4'))
rtol = float(env('YB_RTOL', '1e-2'))
wall_limit = float(env('YB_WALL', '0'))
lx, ly = 0.05, 0.1
for d in ('result', 'result/gauss'):
    if not os.path.isdir(d):
        os.mkdir(d)
T0 = time.time()


class Stamped(object):
    """stdout with each line also written, with its time since start, to result/log.txt."""

    def __init__(self, out, path):
        self.out, self.log, self.start = out, open(path, 'w'), True

    def write(self, text):
        self.out.write(text)
        for piece in text.splitlines(True):
            if self.start:
                self.log.write('%.4f ' % (time.time() - T0))
            self.log.write(piece)
            self.start = piece.endswith('\n')
        self.log.flush()

    def flush(self):
        self.out.flush()


sys.stdout = Stamped(sys.stdout, 'result/log.txt')
mydomain = Rectangle(l0=lx, l1=ly, n0=nx, n1=ny, order=2, integrationOrder=2)
numg = 4 * nx * ny
t_init = time.time()
prob = MultiScale(domain=mydomain, ng=numg, np=nump, random=False, rtol=rtol, usePert=False,
                  pert=-2.e-5, verbose=True)
t_init = time.time() - t_init
calls = open('result/dem_calls.csv', 'w')
calls.write('step,call,t_start,wall,cpu,dem_steps_sum,dem_steps_max,particles\n')
TICK = float(os.sysconf('SC_CLK_TCK'))


def cpu_seconds():
    """CPU seconds (user + system) of this process and of msFEM2D's pool workers."""
    total = time.process_time()
    for proc in prob._MultiScale__pool._pool:
        try:
            with open('/proc/%d/stat' % proc.pid) as f:
                fields = f.read().rsplit(')', 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / TICK
        except (IOError, OSError, IndexError):
            pass
    return total

state = {'step': 0, 'call': 0}
n_particles = 400
_apply = prob.applyStrain_getStressTangentDEM


def timed_apply(st=Data()):
    """msFEM2D's DEM call (shear2D + getStressAndTangent2D on every Gauss point), timed."""
    strain = numpy.array(st.toListOfTuples()).reshape(-1, 4)
    ns = numpy.maximum(1e5 * numpy.max(numpy.abs(strain), axis=1), 2).astype(int)  # simDEM.shear2D
    t, c = time.time(), cpu_seconds()
    out = _apply(st=st)
    state['call'] += 1
    calls.write('%d,%d,%.4f,%.4f,%.3f,%d,%d,%d\n' % (state['step'], state['call'], t - T0,
                                                   time.time() - t, cpu_seconds() - c, ns.sum(),
                                                   ns.max(), n_particles))
    calls.flush()
    return out


prob.applyStrain_getStressTangentDEM = timed_apply
disp = Vector(0., Solution(mydomain))
x = mydomain.getX()
bx = FunctionOnBoundary(mydomain).getX()
topSurf = whereZero(bx[1] - sup(bx[1]))
Dbc = whereZero(x[1]) * [0, 1] + whereZero(x[1] - ly) * [0, 1] + whereZero(x[1]) * whereZero(x[0] - .5 * lx) * [1, 1]
Vbc = whereZero(x[1]) * [0, 0] + whereZero(x[1] - ly) * [0, vel] + whereZero(x[1]) * whereZero(x[0] - .5 * lx) * [0, 0]
Nbc = whereZero(bx[0]) * [-confining, 0] + whereZero(bx[0] - lx) * [confining, 0]
surf = open('result/biaxial_surf.dat', 'w')


def record(t, dom, wall, cpu=0.0):
    """Step t's committed state: Gauss stress/strain, coordinates, YADE's top force."""
    stress = prob.getCurrentStress()
    sig = Projector(dom)(stress)
    traction = matrix_mult(interpolate(sig, FunctionOnBoundary(dom)), dom.getNormal())
    force = integrate(traction * topSurf, where=FunctionOnBoundary(dom))
    length = integrate(topSurf, where=FunctionOnBoundary(dom))
    surf.write('%r %r %r %r %r\n' % (t * vel / ly, force[1], length, wall, cpu))
    surf.flush()
    saveGauss2D(name='result/gauss/time_%d.dat' % t, strain=prob.getCurrentStrain(), stress=stress)
    numpy.savez('result/gauss/state_%d.npz' % t,
                gauss_x=numpy.array(Function(dom).getX().toListOfTuples()),
                node_x=numpy.array(dom.getX().toListOfTuples()),
                disp=numpy.array(disp.toListOfTuples()),
                stress=numpy.array(stress.toListOfTuples()).reshape(-1, 2, 2))


record(0, mydomain, 0.0)
json.dump({'nx': nx, 'ny': ny, 'processes': nump, 'confining': -confining, 'steps': steps,
           'vel': vel, 'rtol': rtol, 'gauss_points': numg, 'particles': n_particles,
           'init_seconds': t_init, 'order': 2, 'integrationOrder': 2},
          open('result/run.json', 'w'), indent=1)
t = 0
while t < steps:
    prob.initialize(f=Nbc, specified_u_mask=Dbc, specified_u_val=Vbc)
    t += 1
    state['step'] = t
    print('step %d start' % t)
    t_step, c_step = time.time(), cpu_seconds()
    du = prob.solve(iter_max=100)
    disp += du
    record(t, prob.getDomain(), time.time() - t_step, cpu_seconds() - c_step)
    if wall_limit and time.time() - T0 > wall_limit:
        print('stopped by YB_WALL after step %d' % t)
        break
surf.close()
calls.close()
print('done %d steps in %.1f s' % (t, time.time() - T0))
prob.exitSimulation()
