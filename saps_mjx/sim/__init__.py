"""The simulated experiment: arbitration methods, the shared controller, study configs and the
parameters a fit may move."""
