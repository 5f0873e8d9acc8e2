"""Controller-side trial gains for online tuning: last good set, lease, revert.

An online tuner tries candidate gains on a live controller.  If the tuner
dies mid-experiment (crash, Ctrl-C, lost network) the controller must not
keep a candidate that may be poor or unsafe.  :class:`TrialGains` is the
controller's bookkeeping for that, as a pure state machine (time passed in,
no I/O): the controller calls it from its command handlers and its loop, and
applies whatever parameter set a call returns.

States: *good* (the last good set is applied) and *trial* (a candidate is
applied for one owner, under a lease).  Transitions:

============================  =========================================  ===================
event                         in *trial*                                 in *good*
============================  =========================================  ===================
``begin(t, p, lease, owner)`` same owner: replace the candidate          apply ``p``, *trial*
                              (lease restarts); other owner: refused
``confirm(t, owner)``         candidate becomes the good set, *good*     refused
``renew(t, owner, lease)``    lease restarts                             refused
``run_started(t)``            the trial is now tied to this run          --
``run_ended(t)``              revert (a tied trial not confirmed)        --
``tick(t)``                   revert if the lease expired                --
``owner_lost(owner)``         revert if it is the trial's owner          --
``set_good(p)``               revert semantics: ``p`` is the good set    ``p`` is the good
                              and applied, the trial is cancelled        set and applied
============================  =========================================  ===================

Every method returns the parameter set the controller must apply now, or
``None`` when nothing changes; ``last_revert`` says why the last revert
happened.  Refusals raise :class:`TrialRefused` (answer with a negative ack).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from eha.control.gains import FOPIDParams

__all__ = ["TrialGains", "TrialRefused", "TrialInfo"]


class TrialRefused(ValueError):
    """A trial command that does not fit the current state."""


@dataclass(frozen=True)
class TrialInfo:
    """Read-only view of a running trial."""

    params: FOPIDParams
    owner: str
    expires_at: float
    run_tied: bool


class TrialGains:
    """Last-good / trial bookkeeping of one FOPID parameter set (e.g. ``healthy``).

    Parameters
    ----------
    good : FOPIDParams
        The set in force at start (the controller's configured gains).

    Examples
    --------
    >>> from eha.control.gains import preset
    >>> tg = TrialGains(preset("healthy"))
    >>> cand = preset("healthy").model_copy(update={"kp": 6.0})
    >>> tg.begin(0.0, cand, lease_s=10.0, owner="eha/sim/alive/tuner").kp
    6.0
    >>> tg.tick(11.0).kp, tg.last_revert
    (4.5, 'lease expired')
    """

    def __init__(self, good: FOPIDParams) -> None:
        self._good = good
        self._trial: TrialInfo | None = None
        self.last_revert = ""

    # -- views -------------------------------------------------------------
    @property
    def good(self) -> FOPIDParams:
        """The last good set."""
        return self._good

    @property
    def trial(self) -> TrialInfo | None:
        """The running trial, or None."""
        return self._trial

    @property
    def applied(self) -> FOPIDParams:
        """The set the controller should be running now."""
        return self._trial.params if self._trial else self._good

    # -- tuner commands ------------------------------------------------------
    def begin(self, t: float, params: FOPIDParams, lease_s: float, owner: str) -> FOPIDParams:
        """Apply ``params`` as a trial of ``owner`` until ``t + lease_s``."""
        if not (math.isfinite(lease_s) and lease_s > 0):
            raise TrialRefused(f"lease must be positive and finite, got {lease_s}")
        if not owner:
            raise TrialRefused("a trial needs an owner (the tuner's liveliness key)")
        if self._trial is not None and self._trial.owner != owner:
            raise TrialRefused(f"a trial of {self._trial.owner!r} is running")
        self._trial = TrialInfo(params, owner, t + lease_s, run_tied=False)
        return params

    def confirm(self, t: float, owner: str) -> None:
        """Make the running trial the good set (the applied gains do not change)."""
        tr = self._require(owner)
        if t > tr.expires_at:
            raise TrialRefused("the trial's lease has expired")
        self._good, self._trial = tr.params, None

    def renew(self, t: float, owner: str, lease_s: float) -> None:
        """Extend the running trial's lease to ``t + lease_s``."""
        tr = self._require(owner)
        if not (math.isfinite(lease_s) and lease_s > 0):
            raise TrialRefused(f"lease must be positive and finite, got {lease_s}")
        if t > tr.expires_at:
            raise TrialRefused("the trial's lease has expired")
        self._trial = TrialInfo(tr.params, tr.owner, t + lease_s, tr.run_tied)

    # -- controller events ---------------------------------------------------
    def run_started(self, t: float) -> None:
        """A profile run starts: a running trial now ends with it."""
        if self._trial is not None:
            self._trial = TrialInfo(self._trial.params, self._trial.owner, self._trial.expires_at, True)

    def run_ended(self, t: float) -> FOPIDParams | None:
        """A profile run ended (finished, stopped or aborted): revert an unconfirmed tied trial."""
        if self._trial is not None and self._trial.run_tied:
            return self._revert("run ended without confirmation")
        return None

    def tick(self, t: float) -> FOPIDParams | None:
        """Loop-rate check: revert a trial whose lease has expired."""
        if self._trial is not None and t > self._trial.expires_at:
            return self._revert("lease expired")
        return None

    def owner_lost(self, owner: str) -> FOPIDParams | None:
        """The liveliness token ``owner`` disappeared: revert its trial."""
        if self._trial is not None and self._trial.owner == owner:
            return self._revert(f"owner {owner!r} gone")
        return None

    def set_good(self, params: FOPIDParams) -> FOPIDParams:
        """An ordinary gains command: ``params`` is the good set; cancels a trial."""
        if self._trial is not None:
            self.last_revert = "trial cancelled by a gains command"
        self._good, self._trial = params, None
        return params

    # -- internals -------------------------------------------------------------
    def _require(self, owner: str) -> TrialInfo:
        if self._trial is None:
            raise TrialRefused("no trial is running")
        if self._trial.owner != owner:
            raise TrialRefused(f"the running trial belongs to {self._trial.owner!r}")
        return self._trial

    def _revert(self, reason: str) -> FOPIDParams:
        self._trial = None
        self.last_revert = reason
        return self._good
