"""Exercise checks (see fdp_lite.exercises)."""
