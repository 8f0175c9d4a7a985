"""The exact posterior while it is affordable, then the local estimator rebuilt from every reading.

A mission cannot know at its start how many readings it will take: an asynchronous fleet reads
all along its paths until the formation settles, so the readings bound of a long mission is
far above what most missions take. :class:`SwitchingGP` keeps the exact posterior (eqs. Esmu,
Varmu) up to ``switch_at`` readings (set from the memory limit by the mission), then builds a
:class:`~ecfleet.estimation.local.LocalGP` with the same prior from all readings held and goes
on with it: memory stays bounded and a short mission is never approximated.

The local estimator's noise: floor and inflation
------------------------------------------------
The local estimator is built with at least ``MIN_NOISE_RATIO * lam`` (the band's stability
limit in the surveys it was measured on, :mod:`~ecfleet.estimation.local`). That floor is not
enough on its own once the prior is learned: the band's error grows with the information per
lattice node, ``lam / sigma^2`` times the readings per node cell, and the node spacing follows
the learned width (``d = sqrt(w / 8)``). In the 1 km survey example (200 vehicles, 6 m
apart in a block at the centre, reading at 5 Hz, grid step 31.25 m) the fitted width grows to
``w ~ 1.1e5 m^2`` (length scale 235 m, 7.5 grid steps; ``d = 118 m``, so the band of 9 nodes
spans the whole square) with ``sigma^2 = 0.0028 lam`` (floored to ``0.1 lam``): the square
holds only about 8 x 8 node cells, and by 30,000 readings the central cells hold thousands of
readings each, against fewer than one per cell in the survey behind the floor. Such a band
loses positive definiteness: on the mission's readings, ``lam = 1``, ``w = 1.1e5``, the most
negative eigenvalue of a kriging block's node covariance reaches ``-5e-3 lam`` at ``0.1 lam``
(64,600 readings; posterior variances down to ``1e-5 lam``), ``-3e-2 lam`` at ``0.03 lam``,
and at ``0.01 lam`` it diverges (negative variances at 54,000 readings, a non-positive
innovation variance soon after). A dense block at the centre followed by readings over the
whole square (``tests/test_estimation_switching.py``, ``w = 3e4``) breaks it at ``0.1 lam``
after 15,600 readings. (The survey's first failure, a posterior variance of about -3e-4 after the
rebuild at 28,600 readings, ``lam = 88``, ``w = 1.1e5``, came from the residual's covariance
term, since scaled by ``sqrt(alpha)`` in :class:`~ecfleet.estimation.local.LocalGP`; the
truncation remains.) No fixed ratio is safe, since the readings per node grow with the
mission; so the floor stays and is complemented by inflation:

When the local estimator fails (an :class:`~ecfleet.estimation.base.EstimationError`: a
non-positive innovation variance or a posterior variance below round-off, at the switch, at
an update or at :meth:`SwitchingGP.watch`), it is discarded and rebuilt from every reading with
the noise variance multiplied by :data:`NOISE_GROWTH`, as many times as needed (at most
:data:`MAX_REBUILDS` in a row), with an :class:`~ecfleet.estimation.base.EstimationWarning`.
This is observation-error inflation, as ensemble Kalman filters do when a localised
covariance is overconfident (Li, Kalnay and Miyoshi 2009, Q. J. R. Meteorol. Soc. 135,
523-533): it halves the information per node, the quantity that breaks the band, and it is
conservative, the exact posterior covariance ``K - K (K + sigma^2 I)^-1 K`` being
nondecreasing in ``sigma^2`` (Loewner order), so the estimate is never more certain than its
readings allow. With the readings per node growing linearly, a mission's rebuilds happen at
geometrically growing reading counts and together cost about as much as one more pass over
its readings. The readings are kept after the switch for these rebuilds (24 bytes each,
against the ``(2 radius + 1)^2`` doubles per node of the band).
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import NDArray

from ecfleet.checks import check_int, check_points, check_values
from ecfleet.estimation.base import (
    EstimationError,
    EstimationWarning,
    FieldEstimator,
    WrappingEstimator,
    check_setup,
)
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.local import MIN_NOISE_RATIO, LocalGP

OWNER = "SwitchingGP"

# Factor of the local estimator's noise variance at each rebuild after it failed (module
# docstring): each rebuild halves the information per lattice node.
NOISE_GROWTH = 2.0

# Most rebuilds in a row: from the floor 0.1 lam, 24 doublings reach 1.7e6 lam, where even a
# million readings weigh less than one noise-free reading; a failure there is not the band's.
MAX_REBUILDS = 24


class SwitchingGP(WrappingEstimator):
    """:class:`~ecfleet.estimation.exact.ExactGP`, replaced by a ``LocalGP`` past ``switch_at`` readings.

    The local estimator uses at least ``MIN_NOISE_RATIO * kernel.variance``, and is rebuilt
    from every reading with ``NOISE_GROWTH`` times its noise variance whenever it fails (see
    the module docstring): an update or a watch never fails on a band that lost positive
    definiteness.

    Parameters
    ----------
    kernel : SquaredExponential
        Prior covariance.
    noise_variance : float
        ``sigma^2`` > 0, field units squared. The local estimator uses at least
        ``MIN_NOISE_RATIO * kernel.variance`` (its stability limit), more after a rebuild.
    grid : array of shape (G, 2)
        Evaluation points, m.
    switch_at : int
        Most readings the exact posterior holds, >= 1; the update that would exceed it
        switches to the local estimator.
    step, radius : optional
        The local estimator's options (see :class:`~ecfleet.estimation.local.LocalGP`).

    Attributes
    ----------
    switched_after_ : int or None
        Readings held when it switched, or None while exact.
    rebuilds_ : int
        Times the local estimator failed and was rebuilt with a larger noise variance.

    Raises
    ------
    EstimationError
        From :meth:`update` or :meth:`watch` only if the local estimator still fails after
        ``MAX_REBUILDS`` rebuilds in a row (the exact estimator's own errors pass through).
    """

    def __init__(
        self,
        kernel: SquaredExponential,
        noise_variance: float,
        grid: NDArray[np.float64],
        *,
        switch_at: int,
        step: float | None = None,
        radius: int = 9,
    ) -> None:
        kernel, noise_variance, grid = check_setup(kernel, noise_variance, grid, OWNER)
        self._switch_at = check_int(switch_at, "switch_at", OWNER, minimum=1)
        self._local_options = {"step": step, "radius": radius}
        self._inner: FieldEstimator = ExactGP(kernel, noise_variance, grid)
        self._start_store()  # every reading, for the local builds
        self._watch = np.zeros((0, 2))
        self.switched_after_: int | None = None  # readings held when it switched, or None
        self.rebuilds_ = 0

    @property
    def switch_at(self) -> int:
        """Most readings the exact posterior holds."""
        return self._switch_at

    def watch(self, points: NDArray[np.float64]) -> None:
        """Keep the variance at ``points`` (P, 2) current, also across the switch and rebuilds."""
        self._watch = check_points(points, "points", f"{OWNER}.watch", allow_empty=True).copy()
        if self.switched_after_ is None:
            self._inner.watch(self._watch)
            return
        try:
            self._inner.watch(self._watch)
        except EstimationError as error:
            self._inner = self._build_local(NOISE_GROWTH * self._inner.noise_variance, error)

    def update(self, points: NDArray[np.float64], values: NDArray[np.float64]) -> None:
        """Absorb ``values`` (b,) at ``points`` (b, 2); switch when the exact one would hold too many.

        Raises
        ------
        EstimationError
            Only as the class says (after ``MAX_REBUILDS`` rebuilds in a row).
        """
        x = check_points(points, "points", f"{OWNER}.update", allow_empty=True)
        y = check_values(values, x.shape[0], "values", f"{OWNER}.update")
        if x.shape[0] == 0:
            return
        self._store(x, y)
        if self.switched_after_ is not None:
            try:
                self._inner.update(x, y)
            except EstimationError as error:  # the band failed: inflate and rebuild
                self._inner = self._build_local(NOISE_GROWTH * self._inner.noise_variance, error)
            return
        if self._n <= self._switch_at:
            self._inner.update(x, y)
            return
        kernel = self._inner.kernel
        noise = max(self._inner.noise_variance, MIN_NOISE_RATIO * kernel.variance)
        self._inner = self._build_local(noise)
        self.switched_after_ = self._n

    def covariance_quadratic(self, weights: NDArray[np.float64]) -> NDArray[np.float64]:
        """The exact estimator's ``covariance_quadratic``; NotImplementedError after the switch."""
        inner = self._inner
        if not isinstance(inner, ExactGP):
            raise NotImplementedError(f"{OWNER}: no posterior covariance after the switch")
        return inner.covariance_quadratic(weights)

    # -- internals ----------------------------------------------------------------------------

    def _build_local(self, noise: float, failure: EstimationError | None = None) -> LocalGP:
        """A local estimator from every reading at ``noise``, inflated while it fails.

        ``failure`` is the error of the local estimator being replaced (None at the switch):
        then this build is already a rebuild.

        Raises
        ------
        EstimationError
            The last failure, once ``MAX_REBUILDS`` rebuilds in a row have failed.
        """
        kernel, grid = self._inner.kernel, self._inner.grid
        x, y = self._held()
        streak = 0
        while True:
            if failure is not None:
                if streak == MAX_REBUILDS:
                    raise failure
                streak += 1
                self.rebuilds_ += 1
                warnings.warn(
                    f"{OWNER}: the local estimator failed at noise variance "
                    f"{noise / NOISE_GROWTH:.3g} ({failure}); rebuilt from {self._n} readings "
                    f"with {noise:.3g} ({noise / kernel.variance:.3g} x variance)",
                    EstimationWarning,
                    stacklevel=3,
                )
            local = LocalGP(kernel, noise, grid, **self._local_options)  # type: ignore[arg-type]
            try:
                local.watch(self._watch)
                local.update(x, y)
            except EstimationError as error:
                failure, noise = error, NOISE_GROWTH * noise
                continue
            return local
