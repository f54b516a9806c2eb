import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # as the fe2dem CLI does (coupling/cli.py)

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)


@pytest.fixture(scope="session", autouse=True)
def _isolated_rev_cache(tmp_path_factory):
    """Prepared REVs go to a per-session cache, never the user's."""
    old = os.environ.get("FE2DEM_CACHE")
    os.environ["FE2DEM_CACHE"] = str(tmp_path_factory.mktemp("rev-cache"))
    yield
    if old is None:
        os.environ.pop("FE2DEM_CACHE", None)
    else:
        os.environ["FE2DEM_CACHE"] = old
