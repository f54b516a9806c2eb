"""The same bits on every x86-64 CPU: numpy's SIMD code paths (AVX-512's pow and exp differ
from the C library's in the last bit) must not reach a result.

Each check runs a small computation twice in subprocesses, once as this machine runs it
and once with numpy's AVX-512 paths switched off (``NPY_DISABLE_CPU_FEATURES``, numpy's
baseline, what an AVX2 machine runs), and compares the bytes. On a CPU without AVX-512
the two runs are one and the same, so there is nothing to compare: skipped, saying so.
"""
import hashlib
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _avx512_features():
    from numpy._core._multiarray_umath import __cpu_features__
    return [name for name, on in __cpu_features__.items()
            if on and (name.startswith("AVX512") or name == "X86_V4")]


PREPARE = """
import hashlib, numpy as np
from rev.params import BondParams, ParticleParams
from rev.prepare import prepare
a = prepare(ParticleParams(n_particles=30), bonds=BondParams(chi_star=2.0), sigma0=20e6,
            seed=3, cache=False)
h = hashlib.sha256()
for name, v in sorted(a.state_dict().items()):
    h.update(name.encode()); h.update(np.ascontiguousarray(v).tobytes())
print(h.hexdigest())
"""

SOFTENING = """
import hashlib, numpy as np
from fem import DamageParams, DeviatoricDamage
p = DamageParams(young_modulus=30e9, poisson_ratio=0.2, kappa0=1e-4, kappa_f=1e-3)
m = DeviatoricDamage(p, 64, np.zeros(3), 0.0)
kappa = np.linspace(0.0, 5e-3, 64)
d, dd = m.damage(kappa)
print(hashlib.sha256(d.tobytes() + dd.tobytes()).hexdigest())
"""


def _digest(code, disable):
    env = {**os.environ, "PYTHONPATH": ROOT}
    if disable:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(disable)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


@pytest.mark.parametrize("what, code", [("a prepared REV", PREPARE),
                                        ("the softening law's damage", SOFTENING)])
def test_the_same_bits_with_and_without_numpys_avx512_paths(what, code):
    features = _avx512_features()
    if not features:
        pytest.skip("this CPU has no AVX-512: numpy runs its baseline paths already")
    here, baseline = _digest(code, []), _digest(code, features)
    assert len(here) == 64
    assert here == baseline, what
