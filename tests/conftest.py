import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared"
GROUND_MOTIONS = SHARED / "data" / "ground-motions"


@pytest.fixture
def ground_motions() -> Path:
    if not GROUND_MOTIONS.is_dir():
        pytest.skip("../shared/data/ground-motions is not beside this checkout")
    return GROUND_MOTIONS
