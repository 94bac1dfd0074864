"""Where the project's shared data lives.

CI lays `shared/` beside the clone (`../shared` from the repo root); a developer
checkout may have it elsewhere, so /work/shared is the fallback.
"""

from pathlib import Path

_BESIDE_REPO = Path(__file__).resolve().parents[2] / "shared"
SHARED_DIR = _BESIDE_REPO if _BESIDE_REPO.is_dir() else Path("/work/shared")
L5_SAMPLE_DIR = SHARED_DIR / "data" / "l5kit_sample"
L5_SAMPLE_ZARR = L5_SAMPLE_DIR / "single_scene.zarr"
