import os

# Tests run on the CPU with the fast C engine unless they ask for MJX explicitly.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
