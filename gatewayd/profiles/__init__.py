"""Device profiles shipped with gatewayd: data files `NAME.yaml` (docs/profiles.md), not code."""
