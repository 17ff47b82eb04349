"""Many candidate studies rolled out as one batch through one compiled program (common random numbers).

``calibrate`` (a CMA-ES generation's candidates) and ``sensitivity`` (a design's sample points) both
ask: how do these variations of one study do, episode for episode? Each candidate is a
:class:`~saps_mjx.sim.study.Study` with the base study's seed, episodes and population and cells of the same
structure (its own policy, operator or method values, variants and methods); their cells are
concatenated into one grid, so every candidate sees the same episode keys and a candidate's result is
a deterministic function of its values.
"""

from __future__ import annotations

from typing import Callable, Iterator

from saps_mjx.core.run_settings import RunSettings
from saps_mjx.sim.study import Study


def compiled_size(backend, per_round: int, settings: RunSettings) -> int:
    """Episodes per call for ``per_round`` episodes: at most the per-device batch on every device, in
    equal calls (so little of the last one is padding), the same number on every device."""
    devices = backend.n_devices
    calls = -(-per_round // settings.episodes_per_call(backend.default_batch_size(), devices))
    compiled = -(-per_round // calls)
    return -(-compiled // devices) * devices


class CandidateRoller:
    """Rolls lists of candidate studies of ``study``'s shape; compiles on the first list."""

    def __init__(self, setup, study: Study, per_round: int, settings: RunSettings = RunSettings(),
                 log: Callable[[str], None] = lambda _: None):
        self.setup, self.study, self.log = setup, study, log
        self.compiled = compiled_size(setup.backend, per_round, settings)
        self.backend_name = setup.backend.name  # what the rows were rolled out on (a calibration's record)
        self.grid = None

    def _grid(self, candidates: list[Study]):
        """The roller, set to the candidates' concatenated grid (compiled on the first call)."""
        import jax
        import jax.numpy as jnp

        from saps_mjx.rollout.run import GridRoller
        from saps_mjx.rollout.grid import build_cells

        built = [build_cells(s, self.setup.scene) for s in candidates]
        cells = jax.tree.map(lambda *xs: jnp.concatenate(xs), *[c for c, _ in built])
        meta = [dict(m, _owner=k) for k, (_, ms) in enumerate(built) for m in ms]
        if self.grid is None:
            self.grid = GridRoller(self.setup, cells, meta, self.study, self.compiled)
            self.log(f"compiled the rollout for {self.compiled} episodes per call in {self.grid.compile_s:.1f} s")
        else:
            self.grid.use(cells, meta)
        return self.grid

    def rows(self, candidates: list[Study]) -> list[list[dict]]:
        """One list of result rows per candidate, in the order given."""
        by_owner: list[list[dict]] = [[] for _ in candidates]
        for row in self._grid(candidates).rows():
            by_owner[row.pop("_owner")].append(row)
        return by_owner

    def chunk_rows(self, candidates: list[Study], chunks: list[range]) -> Iterator[tuple[int, list[list[dict]]]]:
        """``(i, rows)`` per chunk ``chunks[i]`` (a range of candidates, each of the same number of
        cells), in order, ``rows`` one list per candidate of the chunk. The rows are those :meth:`rows`
        gives (a grid's rows do not depend on how it is cut), so chunks run apart give the same answer."""
        grid = self._grid(candidates)
        per_candidate = grid.total // len(candidates)
        ranges = [(c.start * per_candidate, len(c) * per_candidate) for c in chunks]
        for i, (_, rows) in enumerate(grid.stream(ranges)):
            by_owner: list[list[dict]] = [[] for _ in chunks[i]]
            for row in rows:
                by_owner[row.pop("_owner") - chunks[i].start].append(row)
            yield i, by_owner
