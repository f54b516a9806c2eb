"""A kinematic driver of the contact law: positions and velocities imposed, forces read.

Calls :func:`rev.forces.compute_forces` directly, so that contact-law tests do not depend
on the integrator.
"""
import numpy as np

from rev.contact import LAWS
from rev.contact.linear import LinearParams
from rev.forces import Bonds, Contacts, Particles, compute_forces, output_buffers


class Pair:
    """Two spheres (ids 0 and 1) in a large cubic periodic cell, one Verlet pair and,
    optionally, one bond between them created at the current distance."""

    def __init__(self, r0=1e-3, r1=1e-3, x0=(0.0, 0.0, 0.0), x1=(2e-3, 0.0, 0.0),
                 box=0.05, kn=1e7, kt=1e7, mu=0.5, bond=None, contact=None):
        self.box = box
        self.h = box * np.eye(3)
        self.radius = np.array([r0, r1])
        self.x = np.array([x0, x1], float)
        self.vel = np.zeros((2, 3))
        self.spin = np.zeros((2, 3))
        self.pair_i = np.array([0], np.int32)
        self.pair_j = np.array([1], np.int32)
        self.tang = np.zeros((1, 3))
        self.kn, self.kt, self.mu = kn, kt, mu
        self.contact = contact  # a ContactParams: its law instead of the linear kn, kt, mu
        if bond is None:
            self.bond = dict(kn=0.0, kt=0.0, delta_n0=1.0, delta_t0=1.0, alpha=1.0, chi_star=1.0)
            self.bond_i = np.zeros(0, np.int32)
            self.bond_j = np.zeros(0, np.int32)
            self.bond_ref = np.zeros(0)
        else:
            self.bond = bond
            self.bond_i = np.array([0], np.int32)
            self.bond_j = np.array([1], np.int32)
            self.bond_ref = np.array([np.linalg.norm(self.x[1] - self.x[0])])
        nb = self.bond_i.shape[0]
        self.bond_disp = np.zeros((nb, 3))
        self.bond_chi = np.ones(nb)
        self.bond_damage = np.zeros(nb)
        self.bond_mode = -np.ones(nb, np.int8)
        self.bond_chi_grew = np.zeros(nb, np.int8)
        self.sliding = np.zeros(1, np.int8)

    def forces(self, dt=1e-8, update=True, vgrad=None):
        pos = np.mod(self.x / self.box + 0.5, 1.0)
        b = self.bond
        fields = (b["kn"], b["kt"], b["delta_n0"], b["delta_t0"], b["alpha"], b["chi_star"])
        if self.contact is None:
            law = LinearParams(*(float(v) for v in (self.kn, self.kt, self.mu, *fields, dt)))
        else:
            law = LAWS[self.contact.law].params(self.contact, fields, dt)
        particles = Particles(pos, self.vel, self.spin, self.radius, np.ones(2), np.ones(2))
        contacts = Contacts(self.pair_i, self.pair_j, self.tang, self.sliding, pos.copy(),
                            self.h.copy())
        bonds = Bonds(self.bond_i, self.bond_j, self.bond_ref, self.bond_disp, self.bond_chi,
                      self.bond_damage, self.bond_mode, self.bond_chi_grew)
        out = output_buffers(2)
        compute_forces(law, particles, self.h, np.zeros((3, 3)) if vgrad is None else vgrad,
                       contacts, bonds, out, update)
        self.out = out
        return out.force, out.torque, out.stress_sum, out.counts
