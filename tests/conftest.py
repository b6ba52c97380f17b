"""Shared test set-up: keep torch and BLAS to one thread on the 2-core CI machine."""
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))  # crowdnav_reference, the test oracle

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def orca_demos(tmp_path_factory):
    """``orca_demos(n)``: a bag of n ORCA demonstrations with action noise 0.2 (``snce-nav collect``), made
    once per n for the whole session and shared by the imitation tests."""
    from snce_nav.jobs.collect import collect
    from snce_nav.sim.config import SimConfig

    bags = {}

    def bag(episodes: int) -> Path:
        if episodes not in bags:
            out = tmp_path_factory.mktemp(f"demos{episodes}") / "orca_demos"
            collect(policy_name="orca", config=SimConfig(), episodes=episodes, out_dir=out, noise=0.2, progress=False)
            bags[episodes] = out
        return bags[episodes]

    return bag
