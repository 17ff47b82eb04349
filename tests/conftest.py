import os

# Tests run on the CPU with the fast C engine unless they ask for MJX explicitly.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Tests never write into the user's compilation cache (test_bench sets up its own in a tmp folder).
os.environ.setdefault("SAPS_MJX_NO_CACHE", "1")
# Offscreen rendering needs no display (Mesa or NVIDIA EGL): chosen before mujoco is imported.
from saps_mjx.cli import offscreen_gl  # noqa: E402

offscreen_gl()
