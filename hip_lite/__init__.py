"""hip_lite: a small, runnable reproduction of HiP (Compositional Foundation Models for Hierarchical Planning)."""
from pathlib import Path

__version__ = "0.1.0"

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_DIR.parent
