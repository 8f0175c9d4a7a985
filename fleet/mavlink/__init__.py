"""What the ground station and the simulator share: MAVLink codec, datagram transports, PX4 modes, geodesy, clocks, errors."""
