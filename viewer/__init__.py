"""The live web viewer (viser): 3D fleet, live Delta_ij and link editing, plant commands, plots.

- ``viewer.state``: :class:`viewer.state.FleetState`, the pure state model (what the viewer knows of
  the fleet, fed with wire payloads; the requests it builds from GUI input). No zenoh, viser or clock.
- ``viewer.app``: ``fleet viewer`` and :class:`viewer.app.ViewerNode` (the wiring around the state:
  zenoh, the handlers the GUI calls, the loop; drivable without a browser).
- ``viewer.demo``: ``fleet demo`` (a realtime ``fleet run`` child plus the viewer in-process).
- ``viewer.scene``: the viser scene (hulls, labels, body axes, trails, reference, slots, links).
- ``viewer.gui``: the viser GUI (Formation, Links, Plant, Run info, Plots, View).
- ``viewer.validate``: pure validation (Delta edits, cycle consistency, presets, link specs).

Everything binds to 127.0.0.1 unless ``--host`` says otherwise.
"""
