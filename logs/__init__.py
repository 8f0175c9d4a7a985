"""Mission logs: crash-safe MCAP writing, reading, review and recovery."""
