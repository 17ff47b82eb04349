"""Physics backends: MuJoCo's C engine (``mujoco``) and MJX (``mjx``), behind one interface."""

from saps_mjx.backends.base import (BACKENDS, Backend, backend_class, default_backend_name, make_backend,
                                    resolve_backend_name)

__all__ = ["BACKENDS", "Backend", "backend_class", "default_backend_name", "make_backend", "resolve_backend_name"]
