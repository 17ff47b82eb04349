"""The studies that ship with saps-mjx."""

from experiments.studies import DEFAULT_STUDY, STUDIES, get_study

__all__ = ["DEFAULT_STUDY", "STUDIES", "get_study"]
