"""Flying a mission: in-process with ideal agents (simulate) or over MAVLink (runner, flight
operations, the account of every vehicle), and the simulator set-up built from a mission."""
