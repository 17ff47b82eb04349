"""Step-level records: trajectories, step records, pilot and watch traces, rendering."""
