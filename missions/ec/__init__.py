"""The EC algorithm: the planner (pure: Phase I steps, Phase II Lloyd, a(t)), the EC core that drives
estimator and planner one iteration at a time, the mission model, and the best-known coverage."""
