"""Results stores and their workers: chunks kept on disk, progress, launchers (SLURM, Ray), run logs."""
