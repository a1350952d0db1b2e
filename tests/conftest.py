import os
from pathlib import Path

import sim  # noqa: F401  (selects the OpenGL backend before mujoco is imported)

REPO = Path(__file__).resolve().parents[1]
BONES_DIR = Path(os.environ.get("REGASSIST_BONES_DIR", REPO.parent / "shared" / "data" / "bones"))
