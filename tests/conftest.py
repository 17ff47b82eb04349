import os

# Tests run on the CPU with the fast C engine unless they ask for MJX explicitly.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Offscreen rendering needs no display (Mesa or NVIDIA EGL); set before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")
