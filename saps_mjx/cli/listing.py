"""``saps-mjx list``: list everything the registries hold."""

from __future__ import annotations

import pathlib

from saps_mjx.cli.common import console

NAME = "list"


def add_parser(sub) -> None:
    sub.add_parser("list", help="list scenes, studies, methods, operators, populations, policies, backends",
                   description="List everything the registries hold: scenes (with their variants), studies, "
                               "methods and their parameters, operators and their blocks, populations, policies "
                               "and backends; one line each, unwrapped when piped.")


def listing() -> list[tuple[str, list[str]]]:
    """(section, lines) for ``saps-mjx list``: everything the registries hold."""
    from saps_mjx.sim.arbitration import METHODS, PARAMS
    from saps_mjx.backends import BACKENDS
    from saps_mjx.experiments import STUDIES
    from saps_mjx.experiments.claims import CLAIMS
    from saps_mjx.operators import OPERATORS, operator_blocks
    from saps_mjx.operators.populations import POPULATIONS
    from saps_mjx.policies import POLICIES
    from saps_mjx.scenes import SCENES, get_scene

    scenes = []
    for name in SCENES:
        s = get_scene(name)
        scenes.append(f"{name}: {s.description} (horizon {s.horizon} steps at {1 / s.ctrl_dt:g} Hz)")
        scenes += [f"  - {v.name}  ({v.distance_m:.3f} m)  {v.description}" for v in s.variants]
    methods = [f"{name}: {d.description} [{', '.join(d.params)}]" for name, d in METHODS.items()]
    params = [f"{name}: {p.doc} (default {p.default:g}, in [{p.low:g}, {p.high:g}])" for name, p in PARAMS.items()]
    return [("scenes", scenes),
            ("studies", [f"{name}: {st.description} [{', '.join(m.display for m in st.methods)}]"
                         for name, st in STUDIES.items()]),
            ("validations (saps-mjx validate STUDY)", [f"{name}: {len(claims())} claims of the paper, calibrated by "
                                                       f"experiments/calibrations/{name}.toml"
                                                       for name, claims in CLAIMS.items()]),
            *config_files(),
            ("methods", methods), ("method parameters", params),
            ("operators", list(OPERATORS)),
            ("operator blocks", [f"{kind}: {', '.join(names)}" for kind, names in operator_blocks().items()]),
            ("populations", list(POPULATIONS)),
            ("policies", list(POLICIES)), ("backends", list(BACKENDS))]


CONFIG_FOLDERS = (("sweep configs (saps-mjx sweep|screen FILE)", "sweeps"),
                  ("sensitivity configs (saps-mjx sensitivity FILE)", "sensitivity"))


def config_files() -> list[tuple[str, list[str]]]:
    """The built-in sweep (also ``screen``) and sensitivity configs, each with its description."""
    import tomllib

    from saps_mjx import experiments

    root = pathlib.Path(experiments.__file__).resolve().parent
    sections = []
    for section, folder in CONFIG_FOLDERS:
        paths = sorted((root / folder).glob("*.toml"))
        sections.append((section, [f"experiments/{folder}/{p.name}: "
                                   f"{tomllib.loads(p.read_text()).get('description', '')}" for p in paths]))
    return sections


def run(args, argv) -> int:
    out = console()
    for section, lines in listing():
        out.print(f"[bold]{section}[/]")
        for line in lines:
            out.print(f"  {line}", markup=False, highlight=False)
    return 0
