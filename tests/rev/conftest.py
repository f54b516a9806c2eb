import numpy as np
import pytest

from rev import BondParams, ContactParams, ParticleParams, prepare


@pytest.fixture(scope="session")
def frictional_rev():
    """A 150-sphere frictional REV (no bonds) at 20 MPa."""
    return prepare(ParticleParams(n_particles=150), bonds=BondParams(enabled=False),
                   sigma0=20e6, seed=11)


@pytest.fixture(scope="session")
def bonded_rev():
    """A 150-sphere bonded REV (default bond law, chi* = 2) at 20 MPa."""
    return prepare(ParticleParams(n_particles=150), bonds=BondParams(chi_star=2.0),
                   sigma0=20e6, seed=11)
