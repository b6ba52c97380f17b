"""Shared test set-up: keep torch and BLAS to one thread on the 2-core CI machine."""
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))  # crowdnav_reference, the test oracle
