"""Level 4, nodes of the shared package: the recorder (``fleet record``). The vessel, plant and netem
nodes live beside their numerics (agents/node.py, plant/node.py, netem/node.py). A node imports no
application module, not even through another module (tests/test_layering.py)."""
