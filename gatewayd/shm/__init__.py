"""ROBIN-compatible shared-memory segments: C layouts, the segment + semaphore pair, and the sidecar."""
