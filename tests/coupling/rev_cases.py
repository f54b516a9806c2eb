"""Tiny FE² cases and output readers shared by the coupling tests."""
import os
import shutil
import sys

import h5py
import pytest


def mpiexec():
    """The MPI launcher beside this interpreter: the MPICH of the ``mpich`` wheel, a
    dependency of fe2dem. Missing, it is a failed set-up, never a skipped test (the MPI
    tests are what shows serial = MPI bitwise), and a system ``mpiexec`` elsewhere on PATH
    is not used (an OpenMPI one refuses to run as root and speaks another PMI)."""
    exe = shutil.which("mpiexec", path=os.path.dirname(sys.executable))
    if exe is None:
        pytest.fail(f"mpiexec not found beside {sys.executable}: the mpich wheel (a "
                    f"dependency of fe2dem) provides it; reinstall with pip install -e .")
    return exe


def fields(path):
    """Every dataset of an XDMF series' HDF5 file, by its path."""
    out = {}
    with h5py.File(path) as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()])
                     if isinstance(obj, h5py.Dataset) else None)
    return out


TINY_REV_CASE = """\
name = "tiny_rev"
[mesh]
element = "Q1"
width = 0.05
height = 0.1
nx = 1
ny = 2
[material]
kind = "rev"
particles = 40
realizations = 3
seed = 5
chi_star = 2.0
tangent = "{tangent}"
[loading]
confining_pressure = 20.0e6
platens = "rough"
axial_strain = [{strain}]
[steps]
initial_increment = {increment}
min_increment = 1.0e-4
max_increment = {increment}
[newton]
rtol = 1.0e-4
atol = 1.0
max_iterations = 12
"""


def tiny_case(tangent="perturbation", strain=-0.002, increment="1.0e-3"):
    return TINY_REV_CASE.format(tangent=tangent, strain=strain, increment=increment)


def restart_case():
    """Six steps of the tiny case (a run long enough to be killed in the middle)."""
    return tiny_case(strain=-0.003, increment="5.0e-4")
