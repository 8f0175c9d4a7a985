"""A vehicle's boot clock as its position samples show it: jumps believed only once confirmed.

``time_boot_ms`` goes back when the autopilot reboots and leaps ahead when the vehicle (or the
link, or the simulator's host) was paused. One packet can claim either: a forged
LOCAL_POSITION_NED with a far-future time would otherwise make every genuine sample after it
look like a reboot. So a sample more than :data:`JUMP_MS` from the newest one starts a
*candidate* timeline, held aside. The jump is believed when :data:`CONFIRM_SAMPLES` samples in a
row lie on it (each after the previous one, none more than :data:`JUMP_MS` later), received
over at least :data:`CONFIRM_SPAN` clock seconds and half the time they span on the vehicle's
clock (a burst of forged samples is not a clock running), *and* the current timeline has been
silent meanwhile for :data:`CONFIRM_SILENCE` clock seconds and at least three of its sample
intervals: a rebooted or paused vehicle stops its old timeline, a forger cannot stop the
genuine one. Without signing, a forger who paces a whole consistent timeline while the vehicle
is silent can still be believed: sign the link. A sample on the current timeline, or
:data:`CANDIDATE_TTL` clock seconds without one on the candidate, forgets the candidate; a
sample on neither does not displace a candidate of two samples or more. The vehicle's first
timeline is taken at once but stays *unconfirmed* until it holds :data:`CONFIRM_SAMPLES`
samples: until then a confirmed candidate replaces it without waiting for silence (a forged
packet heard before the vehicle's first genuine one does not become its clock).
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = [
    "CANDIDATE_TTL",
    "CONFIRM_SAMPLES",
    "CONFIRM_SILENCE",
    "CONFIRM_SPAN",
    "JUMP_MS",
    "BootTimeline",
    "Jump",
    "Sample",
]

# A sample this far (ms, either way) from the newest one is off the current timeline: datagrams
# are never reordered by this much, and a reboot takes longer than this.
JUMP_MS = 2_000
# Samples on a new timeline, the first included, before the jump is believed (0.3 s at 10 Hz).
CONFIRM_SAMPLES = 3
# Clock seconds over which a candidate's confirming samples must have been received.
CONFIRM_SPAN = 0.1
# Clock seconds the current timeline must have been silent before a jump is believed (and at
# least three of its sample intervals).
CONFIRM_SILENCE = 0.25
# Clock seconds a candidate timeline waits for its next sample before it is forgotten.
CANDIDATE_TTL = 2.0
# Samples of a candidate kept (the newest ones): they become the history when it is believed.
MAX_CANDIDATE = 16

#: ``(time_boot_ms, (x, y, z), (vx, vy, vz))`` of one position sample.
Sample = tuple[int, tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class Jump:
    """A confirmed jump of the boot clock: the samples of the new timeline, oldest first.

    ``replaced_unconfirmed``: the old timeline never had :data:`CONFIRM_SAMPLES` samples (it
    was not the vehicle's clock, so this is neither a reboot nor a pause).
    """

    from_ms: float
    samples: tuple[Sample, ...]
    replaced_unconfirmed: bool = False

    @property
    def backward(self) -> bool:
        """True for a new boot (the clock went back)."""
        return self.samples[0][0] < self.from_ms

    @property
    def to_ms(self) -> int:
        """The newest time on the new timeline."""
        return self.samples[-1][0]


@dataclass
class BootTimeline:
    """Decides, sample by sample, whether a time belongs to the vehicle's current timeline.

    Attributes
    ----------
    held : int
        Samples that were off the current timeline (each waited on a candidate).
    adopted : int
        Of those, samples of candidates that were confirmed (and are in the history now).
    refused : int
        Of those, samples dropped for good: their candidate was forgotten, or they were on
        neither timeline (never decreases; a candidate still waiting counts in neither).
    """

    held: int = 0
    adopted: int = 0
    refused: int = 0
    _candidate: list[Sample] = field(default_factory=list)
    _received: list[float] = field(default_factory=list)  # clock time of each candidate sample
    _current: float = -float("inf")  # clock time of the newest sample on the current timeline

    def offer(
        self, sample: Sample, history: tuple[float, int] | None, interval: float, now: float
    ) -> tuple[bool, Jump | None]:
        """Judge one sample against the current timeline.

        Parameters
        ----------
        sample : Sample
        history : tuple of (float, int) or None
            The history's newest time (ms) and its number of samples; None when empty.
        interval : float
            The current timeline's usual interval between samples, clock seconds.
        now : float
            Clock seconds.

        Returns
        -------
        fits : bool
            True: the sample is on the current timeline, add it to the history.
        jump : Jump or None
            A jump confirmed by this sample: restart the history with its samples.
        """
        t = sample[0]
        candidate = self._candidate
        if history is None or history[0] - JUMP_MS <= t <= history[0] + JUMP_MS:
            self._current = now
            self._forget()  # the current timeline goes on: the candidate was not a jump
            return True, None
        newest, count = history
        self.held += 1
        received = self._received
        if candidate and now - received[-1] > CANDIDATE_TTL:
            self._forget()
        if candidate and candidate[0][0] - JUMP_MS <= t <= candidate[-1][0] + JUMP_MS:
            if t <= candidate[-1][0]:  # a duplicate or a reordered sample of the candidate
                self.held -= 1
                return False, None
        elif len(candidate) >= 2:
            self.refused += 1  # on neither timeline: it does not displace a candidate
            return False, None
        else:
            self._forget()  # a timeline of its own: the old candidate was never confirmed
        candidate.append(sample)
        received.append(now)
        if len(candidate) > MAX_CANDIDATE:
            self.refused += len(candidate) - MAX_CANDIDATE
            del candidate[:-MAX_CANDIDATE], received[:-MAX_CANDIDATE]
        if len(candidate) < CONFIRM_SAMPLES:
            return False, None
        heard_over = received[-1] - received[0]
        if heard_over < max(CONFIRM_SPAN, 0.5e-3 * (candidate[-1][0] - candidate[0][0])):
            return False, None
        weak = count < CONFIRM_SAMPLES  # the current timeline was never confirmed itself
        if not weak and now - self._current < max(CONFIRM_SILENCE, 3.0 * interval):
            return False, None
        self.adopted += len(candidate)
        jump = Jump(newest, tuple(candidate), replaced_unconfirmed=weak)
        candidate.clear()
        received.clear()
        self._current = now
        return False, jump

    def _forget(self) -> None:
        """Drop the candidate unconfirmed."""
        self.refused += len(self._candidate)
        self._candidate.clear()
        self._received.clear()
