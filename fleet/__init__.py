"""MAVLink fleet: sans-I/O codec, asyncio transport, controller-side fleet link and vehicle simulator."""
