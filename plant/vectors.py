"""The plant's named packed vector (`fleet.foundation.namedvector`): the fleet-wide disturbance d(t) =
amplitude * sin(omega t + phase) + constant that `plant.dynamics` and `plant.integrate` evaluate
and `fleet.run.scenario` packs from a case's [disturbance] table. Pure: numpy only.
"""

from __future__ import annotations

from fleet.foundation.namedvector import Entry, NamedVector

DISTURBANCE = NamedVector("disturbance, fleet-wide", (
    Entry("amplitude", 6, "N, N m", 0.0, "amplitude of the periodic part, per degree of freedom"),
    Entry("phase", 6, "rad", 0.0, "phase of the periodic part"),
    Entry("constant", 6, "N, N m", 0.0, "constant part"),
    Entry("omega", 1, "rad/s", 1.0, "angular frequency of the periodic part"),
))
#: offsets of the entries (the compiled code indexes by them)
DIST_AMP, DIST_PHASE = DISTURBANCE.offset("amplitude"), DISTURBANCE.offset("phase")
DIST_CONST, DIST_OMEGA = DISTURBANCE.offset("constant"), DISTURBANCE.offset("omega")
DIST_SIZE = DISTURBANCE.size
