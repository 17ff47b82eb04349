"""What each command does, as library functions: a study and a folder in, a complete results folder
out. The command line only parses its options, calls one of these and prints what it returns, so a
script does exactly what ``saps-mjx`` does::

    from saps_mjx.experiments import get_study
    from saps_mjx.workflows import run_to_folder

    outcome = run_to_folder(get_study("libero-distance").replace(episodes=4), "results/my-study")
"""

from saps_mjx.workflows.records import manifest
from saps_mjx.workflows.study_run import RunOutcome, run_to_folder

__all__ = ["RunOutcome", "manifest", "run_to_folder"]
