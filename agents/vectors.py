"""The controller's named packed vectors (`fleet.foundation.namedvector`): its gains, its state and its
diagnostics, one entry per element with unit and default; `agents.controllers` indexes them by the
offsets these declarations give, and its docstring shows their tables. Adding a gain is one `Entry`
line here, one offset constant and its use in `agents.controllers`. Pure: numpy only.
"""

from __future__ import annotations

from fleet.foundation.namedvector import REQUIRED, Entry, NamedVector

__all__ = ["DIAG", "GAINS", "REQUIRED", "STATE", "Entry", "NamedVector"]

GAINS = NamedVector("gains, per agent", (
    Entry("L", 6, "1/s", REQUIRED, "observer gain of the estimator (8a)"),
    Entry("P", 6, "-", REQUIRED, "adaptation gain of the estimator (8b)"),
    Entry("K1", 6, "1/s", REQUIRED, "consensus gain of the virtual control v^d (28)"),
    Entry("K2", 6, "1/s (x the robust term's unit)", REQUIRED, "gain of the robust term in tau (37), (51), (52)"),
    Entry("shunt_a", 1, "1/s", 10.0, "shunting model decay rate a (35)"),
    Entry("shunt_b", 1, "m/s", 50.0, "shunting model upper bound b (35)"),
    Entry("shunt_d", 1, "m/s", 50.0, "shunting model lower bound d (35)"),
    Entry("sat_width", 1, "m/s", 1.0, "LSMC boundary-layer width of sat(z) (52)"),
    Entry("gain_floor", 1, "1/kg", 0.002, "floor of the estimated input gains theta[4k+3] (the projection of 8b)"),
    Entry("law", 1, "code", REQUIRED, "the control law: blc 0, lc 1, lsmc 2 (`agents.controllers.LAWS`)"),
    Entry("dvd", 1, "code", 0.0, "v^d' analytic 0 or filtered 1 (`agents.controllers.DVD_MODES`)"),
    Entry("dvd_tau", 1, "s", 0.01, "time constant of the filtered v^d'"),
    Entry("tau_max", 1, "N, N m", float("inf"), "the vessel's actuator limit: tau is clipped to it"),
))

STATE = NamedVector("controller state, per agent", (
    Entry("v_hat", 6, "m/s, rad/s", 0.0, "observer state (8a); set from the first measurement"),
    Entry("theta", 24, "(see fleet.foundation.regression)", 0.0, "parameter estimates (8b), four per degree of freedom"),
    Entry("vartheta", 6, "m/s", 0.0, "shunting state (35), BLC's robust term"),
    Entry("prev_nu", 6, "m/s, rad/s", 0.0, "the previous sample's measured nu (the estimator's regressor)"),
    Entry("prev_tau", 6, "N, N m", 0.0, "the previous sample's applied tau (the estimator's regressor)"),
    Entry("started", 1, "flag", 0.0, "0 before the first sample, 1 after"),
    Entry("prev_vd", 6, "m/s, rad/s", 0.0, "the previous sample's v^d (the filtered v^d')"),
    Entry("dvd_filt", 6, "m/s^2, rad/s^2", 0.0, "the filtered v^d'"),
))

DIAG = NamedVector("diagnostics, per agent and sample", (
    Entry("e", 6, "m, rad", 0.0, "consensus error (24), as the agent computed it"),
    Entry("z", 6, "m/s, rad/s", 0.0, "z = nu - v^d"),
    Entry("vd", 6, "m/s, rad/s", 0.0, "virtual control v^d (28)"),
))
