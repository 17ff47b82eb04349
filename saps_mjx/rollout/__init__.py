"""Rolling a study out on a backend: set-up, the grid of episodes, run_study, candidate runs."""
