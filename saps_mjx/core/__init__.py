"""What every layer stands on: errors, registries, geometry, faults, run settings, the paper's set-up
and numbers, trace statistics."""
