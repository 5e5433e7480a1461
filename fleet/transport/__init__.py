"""Level 2, the transport: how processes talk (wire format, key expressions, zenoh sessions, node
utilities, the router, option types), nothing about the model. Beside the numerics: neither imports
the other (docs/architecture.md)."""
