"""gatewayd beyond shared memory: segments published over zenoh the way rmw_zenoh does, and the fleet view.

The pure modules (keyexpr, liveliness, attachment, typehash) import neither the zenoh library nor the runtime;
session, publisher and fleet do. See docs/zenoh.md and the wire contract in the interop reference.
"""
