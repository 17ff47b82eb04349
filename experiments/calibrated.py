"""The calibrations that ship with saps-mjx (``calibrations/fitted/``), applied to the studies they fit.

The plain study names (``libero-distance``, ``libero-pro``) run the paper's set-up with the human
operator and these fitted inputs: what a researcher should trust first. Each fit used inputs only
(the policy alone, teleoperation); ``saps-mjx validate STUDY-human`` makes them again.
"""

from __future__ import annotations

import pathlib

from saps_mjx.sim.calibration_file import apply_calibration, read_calibration
from saps_mjx.sim.study import Study

FITTED = pathlib.Path(__file__).resolve().parent / "calibrations" / "fitted"


def with_shipped_calibration(study: Study, fitted_for: str, **changes) -> Study:
    """``study`` (the ``fitted_for`` study's set-up) with the calibration shipped for it applied."""
    return apply_calibration(study, read_calibration(FITTED / fitted_for / "calibration.json")).replace(**changes)
