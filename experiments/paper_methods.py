"""The SAPS paper's five methods with its parameters (eps = 1e-3, blending alpha = 0.5, cosine k = 6).

``PAPER_PAIRED_METHODS`` adds the study's pairing of input devices (keyboard for Blending and
Takeover, gamepad for Cosine in simulation), for operators that model an interface.
"""

from saps_mjx.sim.study import MethodSpec

PAPER_METHODS = (
    MethodSpec("policy"),
    MethodSpec("teleop"),
    MethodSpec("takeover", eps=1e-3),
    MethodSpec("blending", alpha=0.5, eps=1e-3),
    MethodSpec("cosine", k=6.0, eps=1e-3),
)

PAPER_PAIRED_METHODS = (
    MethodSpec("policy"),
    MethodSpec("teleop"),
    MethodSpec("takeover", eps=1e-3, interface="keyboard"),
    MethodSpec("blending", alpha=0.5, eps=1e-3, interface="keyboard"),
    MethodSpec("cosine", k=6.0, eps=1e-3, interface="gamepad"),
)
