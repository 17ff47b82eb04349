"""The SAPS paper's five methods with its parameters (eps = 1e-3, blending alpha = 0.5, cosine k = 6)."""

from saps_mjx.study import MethodSpec

PAPER_METHODS = (
    MethodSpec("policy"),
    MethodSpec("teleop"),
    MethodSpec("takeover", eps=1e-3),
    MethodSpec("blending", alpha=0.5, eps=1e-3),
    MethodSpec("cosine", k=6.0, eps=1e-3),
)
