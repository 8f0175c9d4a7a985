"""What the ground station and the simulator share: codec, datagram transports, PX4 modes, geodesy, clocks, errors."""
