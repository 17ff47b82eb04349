"""The engines behind the commands: sweep, screen, calibrate, sensitivity, validate, probe, claims,
pre-registration, decision maps, bench, training."""
