"""MAVLink fleet: shared MAVLink parts (mavlink/), the ground-station link (gcs/) and the vehicle simulator (sim/)."""
