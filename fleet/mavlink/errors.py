"""Fleet exception hierarchy: our protocol faults versus the peer's."""

from __future__ import annotations

from ecfleet.errors import EcfleetError, InputError, RunFailure


class FleetError(EcfleetError):
    """Base class of every error raised by the fleet link or the simulator.

    Each one is also either a :class:`~ecfleet.errors.RunFailure` (a timeout, a rejected
    command) or an :class:`~ecfleet.errors.InputError` (a port taken, a host or an id
    misconfigured, a key file).
    """


class LinkTimeout(FleetError, RunFailure):
    """A bounded wait ran out: no reply, no heartbeat or no confirming telemetry in time.

    Attributes
    ----------
    vehicle : int | None
        System id of the vehicle waited on, if any.
    what : str
        What was being waited for.
    timeout : float
        The bound that expired, in (sim) seconds.
    """

    def __init__(self, what: str, timeout: float, vehicle: int | None = None) -> None:
        self.vehicle = vehicle
        self.what = what
        self.timeout = timeout
        who = f"vehicle {vehicle}: " if vehicle is not None else ""
        super().__init__(f"{who}timed out after {timeout:g} s waiting for {what}")


class CommandRejected(FleetError, RunFailure):
    """The vehicle answered a command with a COMMAND_ACK result other than ACCEPTED.

    Attributes
    ----------
    vehicle : int
        System id of the vehicle.
    command : int
        MAV_CMD id.
    result : int
        MAV_RESULT code from the ACK.
    """

    def __init__(self, vehicle: int, command: int, result: int, name: str = "") -> None:
        self.vehicle = vehicle
        self.command = command
        self.result = result
        label = name or str(command)
        super().__init__(f"vehicle {vehicle}: command {label} rejected with MAV_RESULT {result}")


class ProtocolViolation(FleetError, RunFailure):
    """We were asked to send something that breaks the protocol (a bug on our side)."""


class PortInUse(FleetError, InputError):
    """A UDP port needed by the simulator or the controller is already bound by another process."""

    def __init__(self, host: str, port: int) -> None:
        self.host = host
        self.port = port
        super().__init__(
            f"UDP port {host}:{port} is already in use; stop the other process or choose another base port"
        )


class HostUnavailable(FleetError, InputError):
    """A host to bind does not resolve or is not an address of this machine.

    Attributes
    ----------
    host : str
        The host as configured.
    problem : str
        What is wrong with it.
    field : str
        The configuration field that named it.
    """

    def __init__(self, host: str, problem: str, field: str = "host") -> None:
        self.host = host
        self.problem = problem
        self.field = field
        super().__init__(
            f"{field} {host!r} {problem}; use an address of this machine such as 127.0.0.1"
        )


class DuplicateSystemId(FleetError, InputError):
    """Two addresses heartbeat with one vehicle's system id (two simulators or vehicles alike).

    Attributes
    ----------
    system_id : int
        The contested id.
    first, second : tuple of (str, int)
        The address the vehicle was discovered at, and the other one.
    """

    def __init__(self, system_id: int, first: tuple[str, int], second: tuple[str, int]) -> None:
        self.system_id = system_id
        self.first = first
        self.second = second
        super().__init__(
            f"system id {system_id} heartbeats from both {first[0]}:{first[1]} and "
            f"{second[0]}:{second[1]}; stop the second vehicle or simulator, or give it other ids"
        )
