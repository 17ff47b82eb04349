"""``saps-mjx validate``: calibrate, predict on an unseen seed, check the paper's claims."""

from __future__ import annotations

import dataclasses
import os

from saps_mjx.cli.common import (
    CLIError,
    add_backend_option,
    add_batch_size_option,
    add_seed_option,
    claim_out,
    console,
    float_in,
    int_in,
    manifest,
    progress_bar,
    run_settings,
)



@dataclasses.dataclass(frozen=True)
class Protocol:
    """A held-out protocol of one study: what it predicts on top of, and what it fits."""
    base: str                 # the study predicted (its shipped input calibration applied)
    config: str               # the calibration config under experiments/calibrations/
    fitted_methods: tuple[str, ...] = ()  # this study's methods the fit used (left out of the accuracy)
    carry_over: bool = False  # the config fits another study; its stand-in parameters carry over
    fitted_on: str = ""       # with carry_over: the study with claims the fit was made on (gated again)


# protocol -> study -> Protocol; "inputs" is every study's own calibration on its inputs
PROTOCOLS = {
    "inputs": {},
    "fit-takeover": {"libero-pro-human": Protocol("libero-pro-scripted", "libero-pro-fit-takeover.toml", ("takeover",))},
    "fit-distance": {"libero-pro-human": Protocol("libero-pro-scripted", "libero-pro-fit-distance.toml", carry_over=True,
                                                        fitted_on="libero-distance-human"),
                     "libero-pro-human-goal-choice": Protocol("libero-pro-goal-choice",
                                                              "libero-pro-goal-choice-fit-distance.toml",
                                                              carry_over=True, fitted_on="libero-distance-human"),
                     "libero-pro-human-goal-choice-3": Protocol("libero-pro-goal-choice-3",
                                                                "libero-pro-goal-choice-3-fit-distance.toml",
                                                                carry_over=True, fitted_on="libero-distance-human"),
                     "libero-pro-human-goal-choice-4": Protocol("libero-pro-goal-choice-4",
                                                                "libero-pro-goal-choice-4-fit-distance.toml",
                                                                carry_over=True, fitted_on="libero-distance-human")},
}

NAME = "validate"


def skill_line(acc: dict) -> str:
    """Skill against the best null per metric (1 - model / null; above 0 beats the rule of thumb), then
    the equivalence counts: the first thing a reader of a validation needs."""
    parts = []
    for metric, name in (("success_rate", "success"), ("intervention_rate", "intervention")):
        s = acc["skill"].get(metric)
        if not s:
            continue
        parts.append(f"{name}: skill {s['mae']['skill']:+.2f} (MAE {100 * s['mae']['model']:.1f} pp against "
                     f"{100 * s['mae']['nulls'][s['mae']['best_null']]:.1f} for null {s['mae']['best_null']}), "
                     f"equivalent {s['equivalent']}/{s['n']}, inside the study's interval "
                     f"{s['inside_study_interval']}/{s['n']}")
    return "; ".join(parts)


def default_name(study: str, episodes: int, paper_episodes: int) -> str:
    """A pre-registration's name: the study (and protocol), with the n when it is not the paper's."""
    return study if episodes == paper_episodes else f"{study}-n{episodes}"


def preregister(name: str, plan: dict, what_runs: str) -> int:
    """``--preregister``: commit the plan alone and say which command runs it."""
    from saps_mjx.analyses import preregistration as preregistrations

    where = preregistrations.path_for(name)
    commit = preregistrations.commit(where, plan)
    print(f"pre-registered {name}: {where.relative_to(preregistrations.PROJECT_ROOT)} in commit {commit[:12]}, "
          f"seed {plan['seed']}; {what_runs} is the same command without --preregister")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("validate", help="calibrate on cheap inputs, predict, and check the paper's claims",
                        description="The trust protocol (docs/trust.md): pre-register the run, calibrate on "
                                    "the policy alone and teleoperation (experiments/calibrations/STUDY.toml), "
                                    "predict every shared-autonomy condition on the pre-registered seed at the "
                                    "paper's n, gate on the inputs re-measured there, and write the paper's "
                                    "claims, coverage, error, rank and decision agreement (validation.md).")
    p.add_argument("study", help="a study with claims (libero-distance-human, libero-pro-human, ...) or a chain "
                                 "protocol (calvin-chains-release: it and calvin-chains-evidence on one seed, scored "
                                 "against the paper's Table 1 with null models)")
    p.add_argument("--episodes", type=int_in(1), help="prediction episodes per cell (default: the paper's n)")
    add_seed_option(p, help="prediction seed (default: drawn from the pre-registration's "
                                                  "hash; a seed given here is reported as chosen by hand)")
    p.add_argument("--budget", type=float_in(0.0, 1.0), help="intervention budget of the decision agreement "
                                                               "(fraction of steps; default 0.3)")
    p.add_argument("--protocol", default="inputs", choices=tuple(PROTOCOLS),
                   help="inputs: calibrate on the policy alone and teleoperation, predict every shared-autonomy "
                        "method; fit-takeover (libero-pro-human): on top of the shipped input calibration, fit the "
                        "stand-in's near_sight_m and rebind_m to Takeover and predict Blending and Cosine; "
                        "fit-distance (libero-pro-human, libero-pro-human-goal-choice, libero-pro-human-goal-choice-3, -4): "
                        "fit the stand-in's steerability (near_sight_m; goal-choice: proximity_per_m) to the distance "
                        "study's Blending and Cosine, carry it over and predict every LIBERO-PRO cell")
    p.add_argument("--calibration", metavar="FILE", help="reuse a calibration.json instead of calibrating")
    p.add_argument("--calibration-episodes", type=int_in(1), help="calibration episodes per cell and candidate")
    p.add_argument("--generations", type=int_in(1), help="CMA-ES generations (default: the config's)")
    p.add_argument("--out", help="output folder (default results/validate/STUDY)")
    add_backend_option(p)
    add_batch_size_option(p)
    p.add_argument("--preregister", action="store_true",
                   help="write the run's plan to experiments/preregistrations/NAME.json and commit it alone "
                        "(refused on uncommitted model changes); runs nothing. The prediction run then needs it")
    p.add_argument("--name", help="the pre-registration's name (default: STUDY, with -PROTOCOL for a held-out "
                                  "protocol and -nEPISODES when --episodes is not the paper's n)")
    p.add_argument("--unregistered", action="store_true",
                   help="an exploratory run without a pre-registration: reported as such, never as a prediction")
    p.add_argument("--quiet", action="store_true", help="no progress display")


def run(args, argv) -> int:
    from saps_mjx.analyses import calibration
    from saps_mjx.sim.calibration_file import read_calibration
    from saps_mjx.experiments import get_study
    from saps_mjx.experiments.claims import CALIBRATIONS, CELLS, CLAIMS, PAPER_EPISODES, far_variants
    from saps_mjx.reports.claims_report import claims_console
    from saps_mjx.scenes import get_scene
    from saps_mjx.analyses import preregistration as preregistrations
    from saps_mjx.analyses.validate import DEFAULT_BUDGET, check_prediction_seed, preregistration, validate

    from saps_mjx.experiments.calvin import CHAIN_PROTOCOLS

    if args.study in CHAIN_PROTOCOLS:
        return run_chains(args, argv, CHAIN_PROTOCOLS[args.study])
    if args.study not in CLAIMS:
        raise CLIError(f"STUDY: no claims are listed for {args.study!r}; choose from {', '.join(CLAIMS)}")
    protocol = Protocol(args.study, f"{args.study}.toml")
    if args.protocol != "inputs":
        if args.study not in PROTOCOLS[args.protocol]:
            raise CLIError(f"--protocol {args.protocol}: defined for {', '.join(PROTOCOLS[args.protocol])}, "
                           f"not {args.study!r}")
        protocol = PROTOCOLS[args.protocol][args.study]
    config = calibration.load_config(CALIBRATIONS / protocol.config, get_study,
                                     episodes=args.calibration_episodes, generations=args.generations,
                                     backend=args.backend, batch_size=args.batch_size)
    study = get_study(protocol.base).replace(episodes=args.episodes or PAPER_EPISODES[args.study]).validated()
    if args.seed is not None:
        if not args.unregistered:
            raise CLIError("--seed: a pre-registered run takes the seed its plan draws; give --unregistered for "
                           "an exploratory run on a seed of your own")
        check_prediction_seed(study.replace(seed=args.seed), config)
    scene = get_scene(study.scene)
    far = far_variants(study)
    record = read_calibration(args.calibration) if args.calibration else None
    suffix = "" if args.protocol == "inputs" else f"-{args.protocol}"
    name = args.name or default_name(args.study + suffix, study.episodes, PAPER_EPISODES[args.study])
    budget = DEFAULT_BUDGET if args.budget is None else args.budget
    cells = CELLS[args.study](far)
    plan = preregistration(study, CLAIMS[args.study](), cells, config, budget,
                           record.get("path", "") if record else "", protocol.fitted_methods, protocol.carry_over, name)
    if args.preregister:
        return preregister(name, plan, "the prediction run")
    registered = None if args.unregistered else preregistrations.binding(preregistrations.path_for(name), plan)
    source_cells = ()
    if protocol.fitted_on:
        source_cells = CELLS[protocol.fitted_on](far_variants(config.study))
    out = claim_out(args, args.out, os.path.join("results", "validate"), args.study + suffix)
    done = out / "manifest.json"
    if done.exists():  # a finished validation is never written over
        raise CLIError(f"--out {out}: holds a finished validation ({done.name}), kept as it is; name another "
                       f"folder, or remove it to run again")
    err = console(stderr=True)
    bar, on_progress = progress_bar(err, args.quiet)
    with bar:
        written = validate(study, CLAIMS[args.study](), config, scene, out, cells=cells,
                           settings=run_settings(args), record=record, seed=args.seed, log=err.print,
                           on_progress=on_progress, budget=budget, registered=registered, name=name,
                           source_cells=source_cells,
                           fitted_methods=protocol.fitted_methods, carry_over=protocol.carry_over,
                           manifest=lambda study, **info: manifest(study, argv, **info))
    console().print(claims_console(written["claims"]))
    gate = written["input_gate"]
    if gate["inputs"]:
        print(f"input gate: {'passed' if gate['passed'] else 'FAILED on ' + ', '.join(gate['failed'])}")
    own = written.get("own_study_gate")
    if own and own["inputs"]:
        print(f"input gate of {own['study']}, the study the fit was made on, with the fitted values: "
              f"{'passed' if own['passed'] else 'FAILED on ' + ', '.join(own['failed'])}")
    acc = written["accuracy"]
    if acc:
        print(skill_line(acc) + ("" if gate["passed"] else " -- simulated outcomes, not predictions"))
    print(f"validation of {args.study}: {out / 'validation.md'}")
    return 0


def run_chains(args, argv, protocol: dict) -> int:
    """A chain protocol: pre-register, or run both versions on the plan's seed and score them."""
    from saps_mjx.analyses import preregistration as preregistrations
    from saps_mjx.experiments import get_study
    from saps_mjx.experiments.calvin import PAPER_CHAIN_EPISODES
    from saps_mjx.analyses.validate import chain_preregistration, validate_chains

    for flag, given in (("--seed", args.seed is not None), ("--budget", args.budget is not None),
                        ("--protocol", args.protocol != "inputs"), ("--calibration", bool(args.calibration)),
                        ("--calibration-episodes", args.calibration_episodes is not None),
                        ("--generations", args.generations is not None)):
        if given:
            raise CLIError(f"{flag}: not used by the chain protocol {args.study} (no calibration; the seed is "
                           f"drawn from its pre-registration)")
    episodes = args.episodes or PAPER_CHAIN_EPISODES
    study = get_study(args.study).replace(episodes=episodes).validated()
    comparison = get_study(protocol["comparison"]).replace(episodes=episodes).validated()
    name = args.name or default_name(args.study, episodes, PAPER_CHAIN_EPISODES)
    # a replication (a plan of its own name, so its own seed) states its own rule
    decides = protocol.get("replications", {}).get(name, protocol["decides"])
    rule = protocol.get("rule", "success")
    plan = chain_preregistration(study, comparison, decides, name, rule)
    if args.preregister:
        return preregister(name, plan, "the run")
    registered = None if args.unregistered else preregistrations.binding(preregistrations.path_for(name), plan)
    out = claim_out(args, args.out, os.path.join("results", "validate"), args.study)
    err = console(stderr=True)
    bar, on_progress = progress_bar(err, args.quiet)
    with bar:
        written = validate_chains(study, comparison, out, decides=decides, rule=rule, settings=run_settings(args),
                                  registered=registered, name=name, log=err.print, on_progress=on_progress,
                                  manifest=lambda study, **info: manifest(study, argv, **info))
    for version, scored in written["scores"].items():
        sk = scored["skill"]
        print(f"{version}: success skill {sk['success']['mae']['skill']:+.2f}, Mean/5 skill "
              f"{sk['mean_of_5']['mae']['skill']:+.2f}, human-share skill {sk['human']['mae']['skill']:+.2f} "
              f"(best nulls {sk['success']['mae']['best_null']}, {sk['human']['mae']['best_null']}); input gate "
              f"{'passed' if scored['input_gate']['passed'] else 'FAILED on ' + ', '.join(scored['input_gate']['failed'])}")
    print(f"by the pre-entered rule ({written['decision']['by']}): {written['decision']['default']}")
    print(f"chains of {args.study}: {out / 'chains.md'}")
    return 0
