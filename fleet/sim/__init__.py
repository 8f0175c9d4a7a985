"""The vehicle simulator: PX4-like quadrotors speaking MAVLink (sans-I/O vehicles, kinematics, asyncio shell)."""
