"""Benchmarks of gatewayd, each a ratio to a baseline measured in the same run: `python -m tools.bench`.

    overhead  CPU per poll of the real daemon vs a bare pymodbus read loop doing the same requests
    publish   Layout.pack + Segment.try_publish of a 200-byte struct vs a C sem_wait/memcpy/sem_post loop
    rss       resident memory of the daemon on the demo map vs a bare `import pymodbus, structlog, ...`

Figures, machine and reproducing command are recorded in docs/performance.md. Speed is measured here and only
here, never in a timed unit test; tests/test_bench_smoke.py only checks that `--quick` still runs.
"""
