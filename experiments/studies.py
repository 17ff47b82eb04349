"""Built-in studies, by name. ``saps-mjx run NAME`` runs one; ``saps-mjx list`` lists them."""

from __future__ import annotations

from saps_mjx.study import MethodSpec, Study

PAPER_METHODS = (
    MethodSpec("policy"),
    MethodSpec("teleop"),
    MethodSpec("takeover", eps=1e-3),
    MethodSpec("blending", alpha=0.5, eps=1e-3),
    MethodSpec("cosine", k=6.0, eps=1e-3),
)

STUDIES: dict[str, Study] = {
    "libero-distance": Study(
        name="libero-distance", scene="pick", methods=PAPER_METHODS, episodes=100,
        description="The SAPS paper's LIBERO study: policy, teleop, takeover, blending (alpha=0.5) and "
                    "cosine (k=6), eps=1e-3, at the nominal box position and the nine offsets."),
    "cosine-k": Study(
        name="cosine-k", scene="pick",
        methods=(MethodSpec("policy"),) + tuple(MethodSpec("cosine", k=k, label=f"cosine_k{k:g}")
                                                for k in (0.5, 1, 2, 4, 6, 10, 20)),
        episodes=20,
        description="Cosine arbitration's sigmoid steepness k swept from 0.5 to 20 against policy-only."),
    "oracle": Study(
        name="oracle", scene="pick", methods=(MethodSpec("teleop"),), episodes=10,
        operator_params={"dir_noise": 0.0, "mag_noise": 0.0, "delay_steps": 0, "always_active": True},
        description="Scene check: a noise-free, delay-free operator alone must solve every variant."),
}

DEFAULT_STUDY = "libero-distance"


def _more_studies() -> None:
    # The other benchmarks' studies live beside their scenes' docs; imported late (they import this).
    from experiments.calvin import STUDIES as calvin
    from experiments.libero_pro import STUDIES as libero_pro
    STUDIES.update(libero_pro)
    STUDIES.update(calvin)


_more_studies()


def get_study(name: str) -> Study:
    if name not in STUDIES:
        raise ValueError(f"study: unknown study {name!r}; choose one of {', '.join(STUDIES)}")
    return STUDIES[name]
