"""Missions: the EC planner, mission files, and the `ecfleet` command line."""
