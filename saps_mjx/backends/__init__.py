"""Physics backends behind one interface: ``mujoco`` (MuJoCo's C engine, the default on CPUs), ``warp``
(MuJoCo Warp's kernels behind the C engine's loop, the default on an NVIDIA GPU with the warp extra),
``mjx`` (MuJoCo in JAX, the default on other accelerators), ``mjx-warp`` (MJX's program with MuJoCo
Warp's physics) and ``host`` (alias ``libero``: environments stepped in Python). Each declares its
:class:`~saps_mjx.backends.base.Capabilities`; ``auto`` is resolved by
:func:`~saps_mjx.backends.base.resolve_choice`."""

from saps_mjx.backends.base import (BACKENDS, Backend, Capabilities, backend_class, capabilities_of,
                                    default_backend_name, make_backend, resolve_backend_name, resolve_choice)

__all__ = ["BACKENDS", "Backend", "Capabilities", "backend_class", "capabilities_of", "default_backend_name",
           "make_backend", "resolve_backend_name", "resolve_choice"]
