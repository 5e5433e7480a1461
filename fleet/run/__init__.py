"""Level 3, one run: a scenario turned into a run (schema, run options, the link model and stale
policy) and the pieces the engine and the nodes share (the compiled closed-loop sample, metrics,
link buses, node outages, MCAP recordings). Imports the foundation, the numerics and the transport;
never a node or an application (docs/architecture.md)."""
